"""Model numbers, leg IK against Pinocchio FK, the spline gait, eq. 2/3 and the arm swing."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from firmware_py.arm_swing import ARM_GAIN, RATE_FRACTION, arm_displacement
from firmware_py.gait import (ARM_LEAD_EXTRA_S, PHASE_SWING_L, PHASE_SWING_R, GaitParams, plan_standing,
                              plan_walk, support_margin, swing_via_points)
from firmware_py.leg_ik import IKError, leg_ik, legs_ik
from firmware_py.model import GRAVITY, UPPER_JOINTS, nominal_model
from firmware_py.multibody import NM_TO_KGCM2S2, yaw_moment_eq3, zmp_eq2
from firmware_py.servo_map import servo_chain_delay_s


@pytest.fixture(scope="module")
def model():
    return nominal_model()


@pytest.fixture(scope="module")
def walk(model):
    return plan_walk(model, GaitParams(n_steps=3))


# ---------------------------------------------------------------- model
def test_model_masses_match_the_datasheet(model):
    hw = model.hardware["robot"]
    assert model.total_mass == pytest.approx(sum(hw["link_masses_kg"].values()), rel=1e-9)
    upper_links = ["waist_link", "torso", "neck_link", "head"] + [
        k for k in hw["link_masses_kg"] if k.startswith(("l_shoulder", "l_upper_arm", "l_lower", "l_wrist",
                                                           "l_gripper", "r_shoulder", "r_upper_arm", "r_lower",
                                                           "r_wrist", "r_gripper"))]
    pend = model.upper_body_pendulum("pitch")
    assert pend.m_u == pytest.approx(sum(hw["link_masses_kg"][k] for k in upper_links), rel=1e-9)
    arm = model.arm_params()
    arm_links = [k for k in upper_links if k[:2] in ("l_", "r_")]
    assert arm.m_a == pytest.approx(sum(hw["link_masses_kg"][k] for k in arm_links), rel=1e-9)


@pytest.mark.parametrize("axis,joint,col", [("pitch", "WaistPitch", 0), ("roll", "WaistRoll", 1)])
def test_pendulum_predicts_the_com_shift_of_a_waist_tilt(model, axis, joint, col):
    pend = model.upper_body_pendulum(axis)
    d = 0.02
    up = model.standing_upper_q.copy()
    q0 = model.q_full(model.standing_leg_q, up)
    up[UPPER_JOINTS.index(joint)] += pend.joint_sign * d    # tilt the COM by +d towards +x / +y
    q1 = model.q_full(model.standing_leg_q, up)
    m0, c0, _ = model.subtree(joint, q0)
    m1, c1, _ = model.subtree(joint, q1)
    expect = pend.l_u * (np.sin(pend.alpha + d) - np.sin(pend.alpha))
    assert c1[col] - c0[col] == pytest.approx(expect, rel=1e-6)
    assert pend.z_o == pytest.approx(model.standing_base_height + 0.04, abs=1e-6)


def test_arm_lever_and_sign(model):
    arm = model.arm_params()
    up = model.standing_upper_q.copy()
    up[UPPER_JOINTS.index("RShoulderPitch")] += 0.01
    _, c0, _ = model.subtree("RShoulderPitch", model.q_full(model.standing_leg_q))
    _, c1, _ = model.subtree("RShoulderPitch", model.q_full(model.standing_leg_q, up))
    assert c1[0] - c0[0] == pytest.approx(arm.dx_dpitch_sign * arm.l_arm * np.sin(0.01), rel=1e-6)
    assert arm.delta_y > 0.05


def test_batch_fk_equals_pinocchio(model):
    rng = np.random.default_rng(2)
    lq, uq, b = rng.uniform(-0.6, 0.6, (6, 12)), rng.uniform(-0.6, 0.6, (6, 16)), rng.uniform(-1, 1, (6, 3))
    batch = model.body_coms_batch(lq, uq, b)
    for k in range(6):
        np.testing.assert_allclose(batch[k], model.body_coms(model.q_full(lq[k], uq[k], b[k])), atol=1e-12)


# ---------------------------------------------------------------- IK
def test_leg_ik_inverts_pinocchio_fk(model):
    rng = np.random.default_rng(11)
    n_ok = 0
    for _ in range(300):
        q = model.standing_leg_q + rng.uniform(-0.35, 0.35, 12)
        L, R = model.foot_poses(q)
        q_ik = legs_ik(model.leg_geometry, L.translation, R.translation, L.rotation, R.rotation)
        L2, R2 = model.foot_poses(q_ik)
        assert np.max(np.abs(pin.log(L.inverse() * L2).vector)) < 1e-9
        assert np.max(np.abs(pin.log(R.inverse() * R2).vector)) < 1e-9
        np.testing.assert_allclose(q_ik, q, atol=1e-8)   # knee bent forward: the unique branch
        n_ok += 1
    assert n_ok == 300


def test_leg_ik_vectorised_and_out_of_reach(model):
    g = model.leg_geometry
    feet = np.array([[0.0, g.hip_y, -0.2], [0.03, g.hip_y, -0.19], [-0.02, g.hip_y + 0.01, -0.21]])
    q = leg_ik(g, "L", feet)
    assert q.shape == (3, 6)
    np.testing.assert_allclose(q[1], leg_ik(g, "L", feet[1]))
    with pytest.raises(IKError, match="out of reach"):
        leg_ik(g, "L", np.array([0.0, g.hip_y, -0.5]))
    with pytest.raises(ValueError):
        leg_ik(g, "X", feet[0])


# ---------------------------------------------------------------- eq. 2 and eq. 3
def test_eq2_reduces_to_the_cart_table_and_eq3_to_a_point_mass():
    dt = 0.001
    t = np.arange(2000) * dt
    x = 0.02 * np.sin(2 * np.pi * t)
    y = 0.03 + 0.0 * t
    z = 0.2 + 0.0 * t
    com = np.stack([x, y, z], 1)[:, None, :]
    m = np.array([3.0])
    zmp = zmp_eq2(m, com, dt)
    xdd = -(2 * np.pi) ** 2 * x
    inner = slice(5, -5)
    np.testing.assert_allclose(zmp[inner, 0], (x - 0.2 / GRAVITY * xdd)[inner], atol=1e-6)
    tz = yaw_moment_eq3(m, com, np.zeros_like(zmp), dt)
    np.testing.assert_allclose(tz[inner], (-3.0 * 0.03 * xdd)[inner], atol=1e-5)
    assert NM_TO_KGCM2S2 == 1e4


def test_arm_displacement_cancels_and_returns():
    dt = 0.001
    t = np.arange(6000) * dt
    env = np.where((t > 1) & (t < 5), np.sin(np.pi * (t - 1) / 4) ** 2, 0.0)
    tz0 = 0.1 * np.cos(2 * np.pi * t / 1.6) * env   # N m, alternating left/right steps
    x, ddx = arm_displacement(tz0, dt, m_a=0.68, delta_y=0.083)
    resid = tz0 + 0.68 * 0.083 * ddx
    assert np.max(np.abs(resid)) < 0.03 * np.max(np.abs(tz0))
    assert abs(x[0]) < 1e-9 and abs(x[-1]) < 1e-9
    assert abs(np.gradient(x, dt)[-1]) < 1e-4
    with pytest.raises(ValueError):
        arm_displacement(tz0, dt, m_a=0.0, delta_y=0.08)


# ---------------------------------------------------------------- the gait
def test_walk_starts_and_ends_standing(model, walk):
    np.testing.assert_allclose(walk.leg_q[0], model.standing_leg_q, atol=1e-6)
    np.testing.assert_allclose(walk.leg_q[-1], model.standing_leg_q, atol=1e-4)
    np.testing.assert_allclose(walk.upper_motion[0], model.standing_upper_q, atol=1e-6)
    np.testing.assert_allclose(walk.upper_motion[-1], model.standing_upper_q, atol=1e-4)
    # the targets lead the motion by the servo chain's delay (24 ms) and a tuned 2.7 ms, so they
    # start a hair ahead
    lead = int(round((servo_chain_delay_s(model.hardware) + ARM_LEAD_EXTRA_S) / walk.dt))
    np.testing.assert_allclose(walk.upper_q[:-lead], walk.upper_motion[lead:], atol=0)
    np.testing.assert_allclose(walk.upper_q[0], model.standing_upper_q, atol=1e-4)
    np.testing.assert_allclose(walk.upper_q[-1], model.standing_upper_q, atol=1e-4)
    # feet side by side at the end, 2 x 8 cm forward for 3 steps (first and last travel one step)
    assert walk.foot_L[-1, 0] == pytest.approx(walk.foot_R[-1, 0])
    assert max(walk.foot_L[-1, 0], walk.foot_R[-1, 0]) == pytest.approx(2 * 0.08)
    assert walk.dt == 0.001 and walk.t[1] - walk.t[0] == pytest.approx(0.001)


def test_walk_is_smooth_and_feet_stay_down_when_loaded(model, walk):
    dq = np.abs(np.diff(walk.leg_q, axis=0))
    assert np.max(dq) < 0.01            # rad per ms: no jumps
    dqq = np.abs(np.diff(walk.leg_q, 2, axis=0))
    assert np.max(dqq) < 1e-4
    down_L = walk.phase != PHASE_SWING_L
    down_R = walk.phase != PHASE_SWING_R
    assert np.max(np.abs(walk.foot_L[down_L, 2])) < 1e-9
    assert np.max(np.abs(walk.foot_R[down_R, 2])) < 1e-9
    assert np.max(walk.foot_L[:, 2]) == pytest.approx(0.025, abs=1e-4)
    # the played joint angles put the feet where the plan says (FK of the trajectory)
    for k in range(0, len(walk), 250):
        L, R = model.foot_poses(walk.leg_q[k])
        np.testing.assert_allclose(L.translation, walk.foot_L[k] - walk.pelvis[k], atol=1e-9)
        np.testing.assert_allclose(R.translation, walk.foot_R[k] - walk.pelvis[k], atol=1e-9)


def test_walk_planned_zmp_inside_support_polygon(model, walk):
    mg = support_margin(model, walk.zmp_world, walk.foot_L, walk.foot_R, walk.phase)
    assert np.min(mg) > 0.002
    assert walk.zmp_margin_m == pytest.approx(np.min(mg))
    # a support polygon check that can fail: the ZMP of standing is the COM projection
    assert walk.zmp_world[0] == pytest.approx(model.com(model.q_full(model.standing_leg_q))[:2], abs=1e-4)
    # feet frame: origin midway between the soles
    np.testing.assert_allclose(walk.zmp_feet, walk.zmp_world - 0.5 * (walk.foot_L + walk.foot_R)[:, :2])


def test_arm_swing_cuts_the_planned_yaw_moment_five_fold(walk):
    no = np.max(np.abs(walk.yaw_moment_no_swing)) * NM_TO_KGCM2S2
    yes = np.max(np.abs(walk.yaw_moment)) * NM_TO_KGCM2S2
    assert no > 500              # the swing leg does make a yaw moment (paper: 1300)
    assert yes <= no / 5
    # scaled down only as far as the shoulder servos' speed budget asks (arm_swing.RATE_FRACTION),
    # then gained (ARM_GAIN): the arms reach 0.79 of the servo's no-load speed
    assert walk.arm is not None and 0.6 < walk.arm.scale < 1.0 and walk.arm.gain == ARM_GAIN
    i_r, i_l = UPPER_JOINTS.index("RShoulderPitch"), UPPER_JOINTS.index("LShoulderPitch")
    rate = np.abs(np.gradient(walk.upper_motion[:, i_r], walk.dt)).max()
    speed = float(nominal_model().hardware["rc_servos"]["RShoulderPitch"]["speed_rad_s"])
    assert 0.75 * speed < rate <= ARM_GAIN * RATE_FRACTION * speed * (1 + 1e-6)
    np.testing.assert_allclose(walk.upper_q[:, i_r] + walk.upper_q[:, i_l], 0.0, atol=1e-12)


def test_no_arm_swing_option(model):
    p = plan_walk(model, GaitParams(n_steps=1), arm_swing=False)
    np.testing.assert_allclose(p.yaw_moment, p.yaw_moment_no_swing)
    assert np.ptp(p.upper_q, axis=0).max() == 0


def test_standing_plan_puts_the_com_where_asked(model):
    target = -0.05 + 0.015   # 15 mm from the heel
    p = plan_standing(model, 1.0, com_x_m=target)
    assert len(p) == 1001 and np.ptp(p.leg_q, axis=0).max() == 0
    com = model.com(model.q_full(p.leg_q[0], None, p.pelvis[0]))
    assert com[0] == pytest.approx(target, abs=1e-5)
    np.testing.assert_allclose(p.zmp_feet[0], [target, 0.0], atol=1e-4)
    L, R = model.foot_poses(p.leg_q[0])
    assert (L.translation + p.pelvis[0])[2] == pytest.approx(0.0, abs=1e-9)
    q = plan_standing(model, 0.5, zmp_des_xy=(0.01, 0.0))
    np.testing.assert_allclose(q.zmp_feet, np.tile([0.01, 0.0], (len(q), 1)))
    assert q.index(10**9) == len(q) - 1 and q.index(-5) == 0


def test_swing_via_points_profiles():
    t, sx, sz = swing_via_points(1.0, 1.5, 9)
    assert t[0] == 1.0 and t[-1] == 1.5 and np.all(np.diff(t) > 0)
    assert sx[0] == 0.0 and sx[-1] == pytest.approx(1.0) and np.all(np.diff(sx) > 0)
    assert sz[0] == 0.0 and sz[-1] == pytest.approx(0.0) and sz[4] == pytest.approx(1.0)
    t3, sx3, sz3 = swing_via_points(1.0, 1.5, 3)          # the plain reading: lift-off, top, touch-down
    np.testing.assert_allclose(sx3, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(sz3, [0.0, 1.0, 0.0])
    with pytest.raises(ValueError):
        swing_via_points(1.0, 1.5, 2)


def test_soft_lift_off_and_landing(model):
    """With the inserted via points the foot leaves and lands with (nearly) zero acceleration,
    so the planned yaw moment T_z0 has no step at lift-off; the 3-point spline jumps there."""
    out = {}
    for n in (3, 9):
        p = plan_walk(model, GaitParams(n_steps=2, swing_via=n), arm_swing=False)
        sw = np.flatnonzero(p.phase == PHASE_SWING_L)
        acc = np.gradient(np.gradient(p.foot_L[:, 0], p.dt), p.dt)
        tz = p.yaw_moment_no_swing
        out[n] = (abs(acc[sw[0]]) / np.max(np.abs(acc[sw])), abs(acc[sw[-1]]) / np.max(np.abs(acc[sw])),
                  np.max(np.abs(np.diff(tz))) / np.max(np.abs(tz)))
    assert out[3][0] > 0.7 and out[3][1] > 0.7 and out[3][2] > 0.2
    assert out[9][0] < 0.12 and out[9][1] < 0.12 and out[9][2] < 0.08


@pytest.mark.parametrize("kw", [dict(cycle_s=1.0), dict(rise_s=0.5), dict(first_swing="X"), dict(dt=0.0),
                                dict(swing_via=2)])
def test_bad_gait_params(kw):
    with pytest.raises(ValueError):
        GaitParams(**kw)


def test_static_feedforward_balances_the_robot(model):
    """With the ground load at the COM projection, gravity minus the sole wrenches leaves no net
    force or moment on the free base: the torques are the ones that hold the posture."""
    rng = np.random.default_rng(4)
    for share in (0.5, 1.0, 0.0, 0.3):
        q = model.standing_leg_q + rng.uniform(-0.05, 0.05, 12)
        base = np.array([0.0, 0.0, 0.2])
        qf = model.q_full(q, None, base)
        com = model.com(qf)
        tau = model.static_leg_torques(q, None, base, com[:2], share)
        g = pin.computeGeneralizedGravity(model.model, model.data, qf)
        pin.computeJointJacobians(model.model, model.data, qf)
        pin.updateFramePlacements(model.model, model.data)
        W = model.total_mass * GRAVITY
        pL = model.data.oMf[model.foot_frame["L"]].translation
        pR = model.data.oMf[model.foot_frame["R"]].translation
        off = com[:2] - (share * pL[:2] + (1 - share) * pR[:2])
        res = g.copy()
        for side, p, s in (("L", pL, share), ("R", pR, 1 - share)):
            J = pin.getFrameJacobian(model.model, model.data, model.foot_frame[side],
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            F = np.array([0, 0, s * W])
            res -= J.T @ np.concatenate([F, np.cross([off[0], off[1], -p[2]], F)])
        assert np.max(np.abs(res[:6])) < 1e-6 * W      # base balanced
        np.testing.assert_allclose(res[6 + model.leg_idx_q - 7], tau)
    # standing on both feet, the knees carry the weight: same torque left and right
    t = model.static_leg_torques(model.standing_leg_q, None, np.array([0, 0, 0.2]),
                                 model.com(model.q_full(model.standing_leg_q))[:2], 0.5)
    assert t[3] == pytest.approx(t[9], rel=1e-6) and abs(t[3]) > 0.3


def test_dynamic_feedforward_at_rest_is_the_static_one(model):
    """No motion and the ZMP below the COM: the inverse dynamics is the quasi-static balance."""
    rng = np.random.default_rng(5)
    zero = np.zeros(model.model.nv)
    for share in (0.5, 1.0, 0.0, 0.3):
        q = model.standing_leg_q + rng.uniform(-0.05, 0.05, 12)
        base = np.array([0.0, 0.0, 0.2])
        qf = model.q_full(q, None, base)
        com = model.com(qf)
        tau, wrench = model.dynamic_leg_torques(qf, zero, zero, com[:2], share)
        np.testing.assert_allclose(tau, model.static_leg_torques(q, None, base, com[:2], share), atol=1e-9)
        W = model.total_mass * GRAVITY
        np.testing.assert_allclose(wrench, [0, 0, W, 0, 0, 0], atol=1e-6 * W)


def test_dynamic_feedforward_obeys_newton_along_a_walk(model, walk):
    """In single support: the ground's force is M (a_com + g) of the planned motion, the swing leg's
    torques need no ground (its RNEA torques plus the rotors' J_r qdd), and the plan's dynamic
    feedforward differs from the quasi-static one by the sway's lateral force at the hip roll."""
    dt = walk.dt
    d1 = lambda x: np.gradient(x, dt, axis=0, edge_order=2)  # noqa: E731
    lv, uv, pv = d1(walk.leg_q), d1(walk.upper_motion), d1(walk.pelvis)
    la, ua, pa = d1(lv), d1(uv), d1(pv)
    rows = np.flatnonzero(walk.phase == PHASE_SWING_L)
    k = int(rows[np.argmax(np.abs(pa[rows, 1]))])     # the sway's largest lateral acceleration
    q = model.q_full(walk.leg_q[k], walk.upper_motion[k], walk.pelvis[k])
    v = model.v_full(lv[k], uv[k], pv[k])
    a = model.v_full(la[k], ua[k], pa[k])
    tau, wrench = model.dynamic_leg_torques(q, v, a, walk.zmp_world[k], 0.0)
    pin.centerOfMass(model.model, model.data, q, v, a)
    acom = model.data.acom[0]
    np.testing.assert_allclose(wrench[:3], model.total_mass * (acom + [0, 0, GRAVITY]), atol=1e-9)
    assert abs(wrench[1]) > 0.5                       # the sway: a lateral force of newtons
    rnea = pin.rnea(model.model, model.data, q, v, a)[model.leg_idx_q - 1]
    np.testing.assert_allclose(tau[:6], rnea[:6] + model.leg_rotor_inertia[:6] * la[k, :6], atol=1e-9)
    dyn = plan_walk(model, GaitParams(n_steps=3), feedforward="dynamic")
    gap = np.abs(dyn.tau_ff - walk.tau_ff).max(axis=0)
    assert gap[7] > 0.3 and gap[1] > 0.3              # hip roll, right and left: N m
    with pytest.raises(ValueError, match="feedforward"):
        plan_walk(model, GaitParams(n_steps=1), feedforward="computed")


def test_walk_feedforward_follows_the_support(walk):
    assert walk.tau_ff.shape == walk.leg_q.shape
    knee_L, knee_R = walk.tau_ff[:, 3], walk.tau_ff[:, 9]
    swing_L = walk.phase == PHASE_SWING_L
    swing_R = walk.phase == PHASE_SWING_R
    # the stance knee works harder than the swinging one
    assert np.mean(np.abs(knee_R[swing_L])) > 3 * np.mean(np.abs(knee_L[swing_L]))
    assert np.mean(np.abs(knee_L[swing_R])) > 3 * np.mean(np.abs(knee_R[swing_R]))


def test_narrower_stance_option(model):
    p = plan_walk(model, GaitParams(n_steps=1, foot_y_m=0.036), arm_swing=False)
    assert p.foot_L[0, 1] == pytest.approx(0.036) and p.foot_R[0, 1] == pytest.approx(-0.036)
    L, R = model.foot_poses(p.leg_q[0])
    assert L.translation[1] == pytest.approx(0.036, abs=1e-9)
