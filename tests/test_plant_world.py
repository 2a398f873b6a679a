"""The plant in PyBullet, in process (no bus): description, standing, sensors vs truth, scenarios."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest

import hsrv_description
from dbc import hsrv_dbc_path
from plant.fsr import nominal_counts_to_force
from plant.hardware import PlantConfig, PlantHardware

G = 9.81
HW = hsrv_description.load_hardware()
Q0 = np.array([HW["standing_pose"]["joints"][n] for n in HW["leg_joints"]])


class Pd:
    """A simple joint PD on the encoder readings (filtered difference for the rate), -> duty."""

    def __init__(self, kp: float = 10.0, kd: float = 0.05) -> None:
        self.kp, self.kd = kp, kd
        self.prev = None
        self.v = np.zeros(12)

    def duty(self, q: np.ndarray, dt: float) -> np.ndarray:
        if self.prev is not None:
            self.v += 0.2 * ((q - self.prev) / dt - self.v)
        self.prev = q
        return self.kp * (Q0 - q) - self.kd * self.v


def run(h: PlantHardware, ticks: int, every: int = 0, on_sample=None) -> None:
    """Stand with the PD for `ticks`, centre pulses to the servos every 20 ms."""
    pd = Pd()
    centre = np.full(16, 1500.0)
    for k in range(ticks):
        h.set_dc_duty(pd.duty(h.read_encoders(), h.DT))
        if h.tick % 20 == 0:
            h.latch_servo_pulses(centre)
        h.step()
        if every and h.tick % every == 0 and on_sample is not None:
            on_sample(h)


# ---- description -------------------------------------------------------------------------------
def test_urdf_every_link_has_inertia_and_mass_is_4_5_kg():
    root = ET.parse(hsrv_description.urdf_path()).getroot()
    links = root.findall("link")
    assert len(links) > 28
    total = 0.0
    for link in links:
        inertial = link.find("inertial")
        assert inertial is not None, link.get("name")
        m = float(inertial.find("mass").get("value"))
        i = inertial.find("inertia")
        diag = [float(i.get(k)) for k in ("ixx", "iyy", "izz")]
        assert m > 0 and all(d > 0 for d in diag), link.get("name")
        total += m
    assert abs(total - 4.5) < 0.05


def test_joint_names_are_the_dbc_signal_suffixes():
    import cantools
    db = cantools.database.load_file(str(hsrv_dbc_path()), strict=False)
    legs = [s.name[len("Duty"):] for s in db.get_message_by_name("DcMotorCmd").signals if s.name.startswith("Duty")]
    upper = [s.name[len("Pulse"):] for s in db.get_message_by_name("ServoPulse").signals if s.name.startswith("Pulse")]
    names = {j.get("name") for j in ET.parse(hsrv_description.urdf_path()).getroot().findall("joint")}
    assert set(legs) == set(HW["leg_joints"]) and len(legs) == 12
    assert set(upper) == set(HW["upper_joints"]) and len(upper) == 16
    assert set(legs) | set(upper) <= names
    assert {"fsr_" + p for p in HW["fsr_pads"]} <= names


def test_urdf_loads_in_pybullet_and_pinocchio():
    c = pb.connect(pb.DIRECT)
    try:
        r = pb.loadURDF(str(hsrv_description.urdf_path()), flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        mass = sum(pb.getDynamicsInfo(r, i, physicsClientId=c)[0] for i in range(-1, pb.getNumJoints(r, physicsClientId=c)))
        assert abs(mass - HW["robot"]["total_mass_kg"]) < 1e-6
    finally:
        pb.disconnect(c)
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(hsrv_description.urdf_path()), pin.JointModelFreeFlyer())
    assert model.nv == 6 + 28
    assert abs(pin.computeTotalMass(model) - HW["robot"]["total_mass_kg"]) < 1e-6
    # the standing pose puts the soles on the floor with the hips 20 cm up
    data = model.createData()
    q = pin.neutral(model)
    q[2] = HW["standing_pose"]["base_height_m"]
    for n, v in HW["standing_pose"]["joints"].items():
        q[model.joints[model.getJointId(n)].idx_q] = v
    pin.framesForwardKinematics(model, data, q)
    for foot in ("l_foot", "r_foot"):
        assert abs(data.oMf[model.getFrameId(foot)].translation[2]) < 1e-6
    assert abs(HW["standing_pose"]["hip_height_m"] - 0.20) < 1e-9


def test_fixed_links_merge_into_the_same_rigid_bodies():
    """World loads the URDF with its fixed links lumped into the moving ones (speed); Pinocchio,
    which lumps fixed joints itself, must see the same body behind every joint."""
    pin = pytest.importorskip("pinocchio")
    from plant.world import merge_fixed_links
    text = hsrv_description.urdf_path().read_text()
    merged, frames, masses = merge_fixed_links(text)
    assert not any(j.get("type") == "fixed" for j in ET.fromstring(merged).findall("joint"))
    assert {"l_foot", "r_foot"} | {f"fsr_{p}_pad" for p in HW["fsr_pads"]} <= set(frames)
    assert abs(sum(masses.values()) - HW["robot"]["total_mass_kg"]) < 1e-9
    a = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    b = pin.buildModelFromXML(merged, pin.JointModelFreeFlyer())
    assert list(a.names) == list(b.names)
    for i in range(1, a.njoints):
        ia, ib = a.inertias[i], b.inertias[i]
        assert abs(ia.mass - ib.mass) < 1e-12, a.names[i]
        np.testing.assert_allclose(ib.lever, ia.lever, atol=1e-12, err_msg=a.names[i])
        np.testing.assert_allclose(ib.inertia, ia.inertia, atol=1e-12, err_msg=a.names[i])
    # the sole frame is the l_foot joint's fixed offset in the ankle-roll link
    host, xyz, rot = frames["l_foot"]
    assert host == "l_ankle_roll_link"
    np.testing.assert_allclose(xyz, [0, 0, -HW["geometry"]["ankle_height_m"]], atol=1e-12)
    # and PyBullet loads that body: mass and centre of mass of the merged foot link
    h = PlantHardware(PlantConfig())
    try:
        foot = h.world.feet[0]
        info = pb.getDynamicsInfo(h.world.robot, foot, physicsClientId=h.world.cid)
        ib = b.inertias[b.getJointId("LAnkleRoll")]
        assert abs(info[0] - ib.mass) < 1e-12
        np.testing.assert_allclose(info[3], ib.lever, atol=1e-12)
    finally:
        h.close()


def test_pad_forces_come_from_the_pad_spheres_contacts():
    """Every pad's force is the contact force of its own sphere along the sole normal; a contact
    of the sole plate (not a pad) is not a pad force."""
    h = PlantHardware(PlantConfig())
    try:
        run(h, 300)
        w = h.world
        pads = HW["fsr"]["pads"]
        expect = np.zeros(8)
        cps = pb.getContactPoints(w.robot, w.floor, physicsClientId=w.cid)
        assert len(cps) == 8
        for cp in cps:
            side = w.feet.index(cp[3])
            o, rot = w.sole_frame(side)
            names = [n for n in HW["fsr_pads"] if n[0] == "LR"[side]]
            centre = {n: o + rot @ [pads[n]["x_m"], pads[n]["y_m"], pads[n]["radius_m"]] for n in names}
            best = min(names, key=lambda n: np.linalg.norm(np.array(cp[5]) - centre[n]))
            assert abs(np.linalg.norm(np.array(cp[5]) - centre[best]) - pads[best]["radius_m"]) < 1e-4
            f = cp[9] * np.array(cp[7]) + cp[10] * np.array(cp[11]) + cp[12] * np.array(cp[13])
            expect[HW["fsr_pads"].index(best)] += f @ rot[:, 2]
        np.testing.assert_allclose(w.pad_force, expect, rtol=1e-9, atol=1e-9)
        assert np.all(expect > 1.0)
        # a plate corner touching (the foot rolled onto its edge) adds nothing to any pad
        o, rot = w.sole_frame(0)
        corner = o + rot @ [0.05, 0.03, 0.003]
        fake = list(cps[0])
        fake[3], fake[5], fake[9] = w.feet[0], tuple(corner), 20.0
        base = w.pad_forces(list(cps), w.foot_states)
        assert w.pad_forces(list(cps) + [tuple(fake)], w.foot_states) == base
        fake[5] = tuple(o + rot @ [0.035, 0.022, 0.0])            # under the L_FL pad: counted there
        more = w.pad_forces(list(cps) + [tuple(fake)], w.foot_states)
        assert more[0] > base[0] + 19.0 and more[1:] == base[1:]
    finally:
        h.close()


# ---- standing -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def standing():
    """Stand 5 s on flat ground; sample sensors and truth every 10 ms after a 1 s settle."""
    h = PlantHardware(PlantConfig(seed=0))
    log = {"adc": [], "zmp": [], "fsr_true": [], "fell": [], "acc": [], "gyro": [], "enc": []}

    def sample(hh):
        if hh.tick < 1000:
            return
        gt = hh.ground_truth()
        log["adc"].append(hh.read_fsr_adc())
        log["zmp"].append(gt.zmp_xy)
        log["fsr_true"].append(gt.fsr_force_true)
        log["fell"].append(gt.fell)
        gyro, acc = hh.read_imu()
        log["acc"].append(acc)
        log["gyro"].append(gyro)
        log["enc"].append(hh.read_encoders() - gt.leg_q)

    run(h, 6000, every=10, on_sample=sample)
    out = {k: np.array(v) for k, v in log.items()}
    out["mass"] = h.total_mass
    out["base_z"] = h.ground_truth().base_pos[2]
    h.close()
    return out


def test_stands_5_s_and_true_fsr_sum_is_mg(standing):
    mg = standing["mass"] * G
    assert not standing["fell"].any()
    assert abs(standing["base_z"] - HW["standing_pose"]["base_height_m"]) < 0.01
    s = standing["fsr_true"].sum(axis=1)
    assert np.all(np.abs(s / mg - 1) < 0.02)


def test_imu_and_encoders_while_standing(standing):
    acc = standing["acc"].mean(axis=0)
    assert abs(acc[2] - G) < 0.15 and np.all(np.abs(acc[:2]) < 0.3)   # torso nearly upright
    assert np.all(np.abs(standing["gyro"].mean(axis=0)) < 0.02)
    step = 2 * np.pi / HW["dc_motors"]["LHipYaw"]["encoder_counts_per_joint_rev"]
    assert np.all(np.abs(standing["enc"]) <= step / 2 + 1e-9)           # encoder error: half a count


def test_zmp_from_fsr_adc_matches_ground_truth(standing):
    f = nominal_counts_to_force(standing["adc"], HW["fsr"])            # nominal chain, per pad
    gain = standing["mass"] * G / f.sum(axis=1)[:100].mean()            # one calibration against m g
    f = f * gain
    assert np.all(np.abs(f.sum(axis=1) / (standing["mass"] * G) - 1) < 0.05)
    hy = HW["geometry"]["hip_half_width_m"]
    pads = HW["fsr"]["pads"]
    xy = np.array([[pads[p]["x_m"], pads[p]["y_m"] + (hy if p.startswith("L") else -hy)] for p in HW["fsr_pads"]])
    zmp = f @ xy / f.sum(axis=1, keepdims=True)
    err = zmp - standing["zmp"]
    rms = np.sqrt((err ** 2).sum(axis=1).mean())
    assert rms < 0.003
    # and the truth is where a 4.5 kg robot with bent knees stands: over the feet, a little forward
    assert np.all(np.abs(standing["zmp"][:, 1]) < 0.005) and np.all(np.abs(standing["zmp"][:, 0]) < 0.02)


# ---- determinism --------------------------------------------------------------------------------
def _trace(seed: int, ticks: int = 400):
    h = PlantHardware(PlantConfig(seed=seed))
    out = []
    run(h, ticks, every=1, on_sample=lambda hh: out.append(
        np.concatenate([hh.read_encoders(), hh.read_fsr_adc(), *hh.read_imu()])))
    h.close()
    return np.array(out)


def test_same_seed_same_readings_tick_for_tick():
    a, b, c = _trace(7), _trace(7), _trace(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


# ---- scenarios ----------------------------------------------------------------------------------
def test_tilt_board_tilts_as_asked():
    h = PlantHardware(PlantConfig(scenario="tilt-board",
                                  scenario_params={"angle_deg": 4.0, "rate_deg_s": 10.0, "start_s": 0.2}))
    angles = {}
    run(h, 900, every=100, on_sample=lambda hh: angles.__setitem__(hh.tick, hh.ground_truth().board_angle))
    gt = h.ground_truth()
    h.close()
    assert abs(angles[200]) < 1e-3
    assert abs(np.degrees(angles[400]) + 2.0) < 0.3          # halfway, front edge rising
    assert abs(np.degrees(angles[900]) + 4.0) < 0.1          # holds at the angle
    assert not gt.fell


def test_push_moves_the_torso():
    def trace(scenario, params):
        h = PlantHardware(PlantConfig(scenario=scenario, scenario_params=params))
        gts = []
        run(h, 800, every=20, on_sample=lambda hh: gts.append(hh.ground_truth()))
        h.close()
        return gts
    flat = trace("flat", {})
    pushed = trace("push", {"time_s": 0.3, "force_n": [6.0, 0.0, 0.0], "duration_s": 0.1})
    dx = np.array([p.base_pos[0] - f.base_pos[0] for p, f in zip(pushed, flat)])
    t = np.array([g.t for g in pushed])
    assert np.all(np.abs(dx[t <= 0.3]) < 1e-6)               # nothing before the push
    assert dx.max() > 0.003                                   # the pelvis is shoved forward
    during = [g for g in pushed if 0.3 < g.t <= 0.4]
    assert all(g.grf[0] < -0.5 for g in during)              # the floor's friction resists it
    assert not pushed[-1].fell


def test_bad_config_is_a_one_line_error():
    with pytest.raises(ValueError, match="unknown scenario"):
        PlantHardware(PlantConfig(scenario="moon"))
    with pytest.raises(ValueError, match="no parameter"):
        PlantHardware(PlantConfig(scenario="push", scenario_params={"forse": 3}))


def test_coasting_motors_let_the_robot_fall():
    h = PlantHardware(PlantConfig())
    h.set_dc_safe("coast")
    h.set_servo_safe("limp")
    for _ in range(1500):
        h.step()
    gt = h.ground_truth()
    h.close()
    assert gt.fell and gt.base_pos[2] < 0.15


def test_perturbations_mass_friction_fsr_gain():
    base = PlantHardware(PlantConfig(seed=2))
    heavy = PlantHardware(PlantConfig(seed=2, mass_scale=1.1, friction=0.4, fsr_gain=1.2,
                                      scenario_params={"link_mass_scale": {"torso": 1.5}}))
    torso = HW["robot"]["link_masses_kg"]["torso"]
    assert abs(heavy.total_mass - (1.1 * base.total_mass + 1.1 * 0.5 * torso)) < 1e-6
    floor = heavy.world.floor
    assert abs(pb.getDynamicsInfo(floor, -1, physicsClientId=heavy.world.cid)[1] - 0.4) < 1e-9
    run(base, 500)
    run(heavy, 500)
    # more weight and a more sensitive film: every pad reads higher
    assert np.all(heavy.read_fsr_adc() > base.read_fsr_adc())
    base.close()
    heavy.close()
    with pytest.raises(ValueError, match="unknown links"):
        PlantHardware(PlantConfig(scenario_params={"link_mass_scale": {"tail": 2.0}}))


def test_ground_yaw_moment_balances_a_twist():
    """A 0.3 N m yaw torque on the pelvis, held by the legs: the floor answers with -0.3 N m."""
    h = PlantHardware(PlantConfig())
    run(h, 300)
    plain_step = h.world.step

    def twisted_step():
        pb.applyExternalTorque(h.world.robot, -1, [0, 0, 0.3], pb.WORLD_FRAME, physicsClientId=h.world.cid)
        plain_step()

    h.world.step = twisted_step
    yaw = []
    run(h, 400, every=20, on_sample=lambda hh: yaw.append(hh.ground_truth().yaw_moment))
    h.close()
    assert abs(np.mean(yaw[5:]) + 0.3) < 0.03


# ---- kinematic wrists and grippers, arms without collision shapes (speed) ----------------------
def test_kinematic_servos_are_not_pybullet_joints_but_report_the_servo_model_angle():
    """The 4 wrist/gripper servos are frozen in PyBullet (mass lumped into the forearm) and their
    angle, in ground truth, is the no-load RC servo model's: rated speed, settles in the deadband."""
    from plant.world import KINEMATIC_SERVOS
    h = PlantHardware(PlantConfig(seed=3))
    try:
        w = h.world
        names = {pb.getJointInfo(w.robot, j, physicsClientId=w.cid)[1].decode()
                 for j in range(pb.getNumJoints(w.robot, physicsClientId=w.cid))}
        assert set(KINEMATIC_SERVOS) and not names & set(KINEMATIC_SERVOS)
        assert set(HW["upper_joints"]) - set(KINEMATIC_SERVOS) <= names and len(w.act_idx) == 28 - len(KINEMATIC_SERVOS)
        mass = sum(pb.getDynamicsInfo(w.robot, i, physicsClientId=w.cid)[0] for i in range(-1, pb.getNumJoints(w.robot, physicsClientId=w.cid)))
        assert abs(mass - HW["robot"]["total_mass_kg"]) < 1e-9
        p = h.params.servo
        up = HW["upper_joints"]
        idx = [up.index(n) for n in KINEMATIC_SERVOS]
        target = np.zeros(16)
        target[idx] = np.clip(0.6, p.q_min[idx], p.q_max[idx]) * np.where(p.q_max[idx] > 0.3, 1, -1)
        pulses = p.centre_us + p.trim_us + p.direction * p.us_per_rad * target
        pd, qs = Pd(), []
        for _ in range(400):
            h.set_dc_duty(pd.duty(h.read_encoders(), h.DT))
            if h.tick % 20 == 0:
                h.latch_servo_pulses(pulses)
            h.step()
            qs.append(h.ground_truth().upper_q[idx])
        qs = np.array(qs)
        rate = np.abs(np.diff(qs, axis=0)) / h.DT
        assert np.all(rate <= p.speed[idx] * (1 + 1e-9)) and np.all(rate.max(axis=0) > 0.9 * p.speed[idx])
        db = p.deadband_us[idx] / p.us_per_rad[idx]
        assert np.all(np.abs(qs[-1] - target[idx]) <= db + 1e-9)
        np.testing.assert_allclose(qs[-1], h.servo.kin_q)
        assert not h.ground_truth().fell
    finally:
        h.close()


def test_arm_links_have_no_collision_shapes_the_rest_do():
    h = PlantHardware(PlantConfig())
    try:
        w = h.world
        arms = {w.link_index[n] for n in w.no_collision_links}
        assert {w.link_index[n] for n in ("l_lower_arm", "r_lower_arm", "l_upper_arm", "r_upper_arm")} <= arms
        shaped = {li for li in range(-1, pb.getNumJoints(w.robot, physicsClientId=w.cid))
                  if pb.getCollisionShapeData(w.robot, li, physicsClientId=w.cid)}
        assert not shaped & arms
        assert {w.torso, w.link_index["head"], w.link_index["pelvis"], *w.feet} <= shaped
    finally:
        h.close()


def _floating_leg_swing(rotor_correction: bool, ticks: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Zero gravity, no floor: one leg swings under joint torques. Returns, per tick, the links'
    angular momentum about the COM with the armature inertia World puts in them (world, N m s)
    and the armature's own share of it (computed here from the link states and the datasheet)."""
    from plant.params import make_params
    from plant.world import PARENT_SHARE_JOINTS, World
    hw = hsrv_description.load_hardware()
    p = make_params(0, hw=hw)
    armature = dict(zip(p.leg_joints, p.dc.j_reflected))
    w = World(hw, armature=armature, rotor_gear=dict(zip(p.leg_joints, p.dc.n.tolist())), floor=False,
              rotor_correction=rotor_correction)
    c, robot = w.cid, w.robot
    pb.setGravity(0, 0, 0, physicsClientId=c)
    n_links = pb.getNumJoints(robot, physicsClientId=c)
    links = list(range(-1, n_links))
    # where World puts the armature: the child link, and for the hip roll and pitch also the parent
    arm_axes = [(w.joint_index[n], np.abs(np.array(w.axis[w.joint_index[n]])), a) for n, a in armature.items()]
    arm_axes += [(w.parent_link[w.joint_index[n]], np.abs(np.array(w.axis[w.joint_index[n]])), a)
                 for n, a in armature.items() if n.endswith(PARENT_SHARE_JOINTS)]
    hip, knee = w.act_idx.index(w.joint_index["LHipPitch"]), w.act_idx.index(w.joint_index["LKneePitch"])
    total, arm = [], []
    for k in range(ticks):
        tau = [0.0] * w.n_act
        tau[hip] = 0.4 * np.sin(2 * np.pi * 4 * k * 1e-3)
        tau[knee] = -0.3 * np.sin(2 * np.pi * 4 * k * 1e-3)
        w.apply_torques(tau)
        w.step()
        w.read()
        m, r, v, L, states = [], [], [], np.zeros(3), {}
        for li in links:
            mass, _, inertia = pb.getDynamicsInfo(robot, li, physicsClientId=c)[:3]
            pos, rot, lin, ang = w.link_state(li)
            states[li] = (rot, ang)
            m.append(mass); r.append(pos); v.append(lin)
            L += rot @ (np.array(inertia) * (rot.T @ ang))
        m, r, v = np.array(m), np.array(r), np.array(v)
        com = (m[:, None] * r).sum(0) / m.sum()
        L += (m[:, None] * np.cross(r - com, v)).sum(0)
        h = np.zeros(3)
        for li, axis, a in arm_axes:
            rot, ang = states[li]
            u = rot @ axis
            h += a * (ang @ u) * u
        total.append(L)
        arm.append(h)
    w.close()
    return np.array(total), np.array(arm)


def test_rotor_correction_removes_the_armatures_fictitious_momentum():
    """A real rotor's momentum is J_r N qd, not the N^2 J_r w the armature inertia gives the link
    (plant/world.py). Floating free, with no external force, the links' own momentum (less the
    armature's share) must stay put. Without the correction the links' total WITH the armature
    is what stays put, so the real momentum swings by the armature's; with it, the external
    torques pay for the armature's momentum (what is left: the 5 ms filter and the gyroscopic
    part the correction leaves out, with the body spinning at 2.5 rad/s here)."""
    total, arm = _floating_leg_swing(True)
    real = total - arm - (total - arm)[0]
    assert np.abs(arm).max() > 1e-2                          # the swing gives the armature momentum
    assert np.abs(real).max() < 0.35 * np.abs(arm).max()
    assert np.abs(real[-1]).max() < 0.1 * np.abs(arm).max()
    total0, arm0 = _floating_leg_swing(False)
    assert np.abs(total0 - total0[0]).max() < 0.05 * np.abs(arm0).max()   # conserved
    assert np.abs(total0 - arm0).max() > 0.8 * np.abs(arm0).max()


def test_compiled_rotor_update_gives_the_reference_loops_numbers():
    """plant/rotor.py writes the correction as straight-line code; on random link states it must
    give the plain loop's momenta, filtered torques, joint torques and base torque exactly."""
    from plant.rotor import reference_update
    h = PlantHardware(PlantConfig())
    try:
        w = h.world
        table = w._rotor_proj
        rng = np.random.default_rng(7)
        n_slots = len(w._read_links)
        got = ([0.0] * len(w._rotor_k), [0.0] * len(w._rotor_f), [0.0] * w.n_act, [0.0] * 3)
        ref = ([0.0] * len(w._rotor_k), [0.0] * len(w._rotor_f), [0.0] * w.n_act, [0.0] * 3)
        for k in range(6):
            quats = rng.normal(size=(n_slots, 4))
            quats /= np.linalg.norm(quats, axis=1, keepdims=True)
            states = [(None, tuple(qt), None, None, None, None, None, tuple(rng.normal(size=3) * 3))
                      for qt in quats.tolist()]
            qd = (rng.normal(size=w.n_act) * 4).tolist()
            a = w._rotor_fn(states, qd, *got, k == 0)
            b = reference_update(*table, states, qd, *ref, k == 0)
            assert a == b == (k > 0)
            for x, y in zip(got, ref):
                assert x == y
        assert any(got[2]) and any(got[3])
    finally:
        h.close()


@pytest.mark.parametrize("scenario", ["flat", "float"])
def test_rotor_correction_as_joint_torques_is_the_same_generalized_force(scenario):
    """World applies the rotor reactions as one base torque plus joint torques (plant/rotor.py):
    from the same state, one step must give the same velocities as applying each parent's
    torque with applyExternalTorque (to round-off; with PyBullet's cached, one-tick-old link
    frames it differed by ~1e-3 of the correction's effect)."""
    h = PlantHardware(PlantConfig())
    try:
        w = h.world
        c = w.cid
        if scenario == "float":
            pb.setGravity(0, 0, 0, physicsClientId=c)
            pb.resetBasePositionAndOrientation(w.robot, [0, 0, 1.0], [0.1, 0.2, 0.05, 0.97], physicsClientId=c)
            pb.resetBaseVelocity(w.robot, [0, 0, 0], [0.3, -0.2, 0.5], physicsClientId=c)
            for j in w.act_idx:
                pb.resetJointState(w.robot, j, 0.2, 0.5, physicsClientId=c)
        pd = Pd()
        for k in range(200):
            q = h.read_encoders()
            h.set_dc_duty(pd.duty(q, h.DT) + 0.5 * np.sin(2 * np.pi * 3 * k * 1e-3))   # keep the legs moving
            h.step()
        assert w.rotor_torques
        tau = h.dc.torque_list(w.qd_sim[:12]) + h.servo.torque_list(w.q_sim[12:], w.qd_sim[12:])
        sid = pb.saveState(physicsClientId=c)
        out = []
        for variant in ("external torques", "World.step", "no correction"):
            pb.restoreState(sid, physicsClientId=c)
            if variant == "World.step":
                w.apply_torques(tau)
                w.step()
            else:
                pb.setJointMotorControlArray(w.robot, w.act_idx, pb.TORQUE_CONTROL, forces=tau, physicsClientId=c)
                if variant == "external torques":
                    for parent, t in w.rotor_torques:
                        pb.applyExternalTorque(w.robot, parent, t, pb.WORLD_FRAME, physicsClientId=c)
                pb.stepSimulation(physicsClientId=c)
            js = pb.getJointStates(w.robot, w.act_idx, physicsClientId=c)
            out.append(np.array([s[1] for s in js] + [v for vec in pb.getBaseVelocity(w.robot, physicsClientId=c) for v in vec]))
        pb.removeState(sid, physicsClientId=c)
        effect = np.abs(out[0] - out[2]).max()
        assert effect > 1e-4                                   # the correction does act on this step
        assert np.abs(out[0] - out[1]).max() < 1e-9 * max(1.0, np.abs(out[0]).max())
    finally:
        h.close()
