"""The arm servo chain of the IFPC wrapper: trim calibration, pulse-range limits, the chain's
delay as the targets' lead, the deadband's side, and the hands' base from the encoders."""
from __future__ import annotations

import json

import numpy as np
import pytest

import hsrv_description
from firmware_py.ifpc import IfpcController, IfpcParams, ifpc_start_pose
from firmware_py.ifpc_controller import IfpcPc104Controller, servo_chain_delay_s
from firmware_py.ifpc_model import UPPER_JOINTS, IfpcModel
from firmware_py.ifpc_motion import EllipseScenario
from firmware_py.servo_map import CALIBRATION_PATH, ServoMapper, ServoTable, load_calibration
from plant.params import make_params
from plant.servo import ServoBank
from tools.calibrate_servos import calibrate


@pytest.fixture(scope="module")
def hw() -> dict:
    return hsrv_description.load_hardware()


# -- calibration ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def calibration_seed0() -> dict:
    return calibrate(0)


def test_bench_procedure_finds_the_builds_trims(calibration_seed0, hw):
    cal = calibration_seed0
    assert cal["fell"] is False
    true = make_params(0).servo.trim_us                  # the plant's build (hidden from firmware)
    nominal = np.array([hw["rc_servos"][n]["trim_us"] for n in UPPER_JOINTS])
    arms = [n for n in cal["trim_us"] if "Shoulder" in n or "Elbow" in n or "UpperArm" in n]
    assert len(arms) == 8
    for n in cal["trim_us"]:
        i = UPPER_JOINTS.index(n)
        assert abs(cal["trim_us"][n] - true[i]) < 1.5, n
    # the datasheet is off by several us on most of them: the calibration is what closes it
    spread = [abs(true[UPPER_JOINTS.index(n)] - nominal[UPPER_JOINTS.index(n)]) for n in arms]
    assert np.median(spread) > 3.0


def test_shipped_table_is_the_procedures_output(calibration_seed0):
    shipped = load_calibration(CALIBRATION_PATH)
    assert shipped is not None
    assert shipped["trim_us"].keys() == calibration_seed0["trim_us"].keys()
    for n, t in calibration_seed0["trim_us"].items():     # the plant's numerics may move a reading
        assert abs(shipped["trim_us"][n] - t) <= 0.5, n    # by a protractor step (0.1 deg = 1 us)


def test_table_applies_the_calibration_and_pulse_range_limits(hw, tmp_path):
    datasheet = ServoTable.from_hardware(hw, calibration=None)
    np.testing.assert_array_equal(datasheet.trim_us, [hw["rc_servos"][n]["trim_us"] for n in UPPER_JOINTS])
    cal = ServoTable.from_hardware(hw, calibration={"trim_us": {"LElbowPitch": -20.0}})
    i = UPPER_JOINTS.index("LElbowPitch")
    assert cal.trim_us[i] == -20.0 and np.delete(cal.trim_us, i).tolist() == np.delete(datasheet.trim_us, i).tolist()
    # every angle in the range is reachable by a pulse: no silent clipping at the pulse limits
    for tb in (datasheet, cal):
        for edge in (tb.min_rad, tb.max_rad):
            back = tb.pulse_to_angle(tb.angle_to_pulse(edge))
            assert np.all(np.abs(back - edge) <= 0.5 / tb.us_per_rad + 1e-12)
    # the range is the joint's limits cut to what the pulses reach (the elbows: -2.2 rad joint
    # limit in the datasheet, pulses end at -1.73 rad)
    j_min = np.array([hw["rc_servos"][n]["min_rad"] for n in UPPER_JOINTS])
    j_max = np.array([hw["rc_servos"][n]["max_rad"] for n in UPPER_JOINTS])
    p_lo = datasheet.pulse_to_angle(np.where(datasheet.direction > 0, datasheet.pulse_min_us, datasheet.pulse_max_us))
    p_hi = datasheet.pulse_to_angle(np.where(datasheet.direction > 0, datasheet.pulse_max_us, datasheet.pulse_min_us))
    np.testing.assert_allclose(datasheet.min_rad, np.maximum(j_min, p_lo))
    np.testing.assert_allclose(datasheet.max_rad, np.minimum(j_max, p_hi))
    # the mapper remembers what it could command, so a return from the limit is not delayed
    m = ServoMapper(datasheet, initial_rad=np.zeros(16))
    for _ in range(30):
        m.update(np.full(16, -3.0))
    _, back = m.update(np.zeros(16))
    assert back[i] == pytest.approx(datasheet.min_rad[i] + datasheet.speed_rad_s[i] * datasheet.frame_period_s)
    bad = tmp_path / "cal.json"
    bad.write_text(json.dumps({"trims": {}}))
    with pytest.raises(ValueError, match="trim_us"):
        ServoTable.from_hardware(hw, calibration=bad)
    assert ServoTable.from_hardware(hw, calibration=tmp_path / "none.json").trim_us.tolist() == datasheet.trim_us.tolist()


# -- the chain's delay ---------------------------------------------------------------------------
def track_ramp(hw, lead_s: float, speed: float = 0.6, load_nm: float = 0.1, seconds: float = 1.5) -> float:
    """Mean (rad) of true - reference for a plant servo (nominal build) whose targets follow a
    ramp through the Atmega's mapper, sent lead_s ahead and offset for a constant load."""
    p = make_params(0, spread=False).servo
    i = UPPER_JOINTS.index("LShoulderPitch")
    bank = ServoBank(p, np.zeros(16))
    r = hw["rc_servos"]["LShoulderPitch"]
    k, db = r["p_gain_nm_per_rad"], r["deadband_us"] / r["us_per_rad"]
    mapper = ServoMapper(ServoTable.from_hardware(hw, calibration=None), initial_rad=np.zeros(16))
    inertia = p.j_reflected + 0.002                             # kg m^2: rotor + a light arm
    load = np.zeros(16)
    load[i] = load_nm
    q, w = np.zeros(16), np.zeros(16)
    errs = []
    pending = None
    for tick in range(int(seconds * 1000)):
        ref = speed * tick * 1e-3
        if pending is not None:
            bank.latch(pending, tick)
            pending = None
        bank.on_tick(tick)
        for _ in range(10):
            w = w + 1e-4 * (bank.torque(q, w) - load) / inertia
            q = q + 1e-4 * w
        if tick % 20 == 0:
            target = np.zeros(16)
            target[i] = ref + lead_s * speed + load_nm / k + db     # the wrapper's load offset
            pending, _ = mapper.update(target)
        if tick > 500:
            errs.append(q[i] - (ref + 1e-3 * speed))
    return float(np.mean(errs))


def test_targets_led_by_the_chain_delay_make_a_loaded_servo_follow_a_ramp(hw):
    lead = servo_chain_delay_s(hw)
    assert 0.02 < lead < 0.03
    good = track_ramp(hw, lead)
    assert abs(good) < 1.5e-3                                   # rad, against 0.6 rad/s
    assert track_ramp(hw, 0.0) < -10e-3                          # unled: trails by ~15 mrad
    assert track_ramp(hw, 0.038) > 5e-3                          # the former lead: 8 mrad ahead


# -- the deadband's side -------------------------------------------------------------------------
def test_servo_offset_keeps_unloaded_joints_in_the_middle_of_their_deadband(hw):
    ctl = IfpcPc104Controller()
    off = ctl._servo_offset(ctl.leg_q0, ctl.upper_q0)
    db = np.array([hw["rc_servos"][n]["deadband_us"] / hw["rc_servos"][n]["us_per_rad"] for n in UPPER_JOINTS])
    for n in ("LUpperArmYaw", "RUpperArmYaw", "LWristRoll", "NeckYaw"):
        i = UPPER_JOINTS.index(n)
        assert abs(off[i]) < 0.5 * db[i], n               # load too small to pick a side
    for n in ("LShoulderPitch", "RShoulderPitch", "LElbowPitch", "RElbowPitch"):
        i = UPPER_JOINTS.index(n)
        assert abs(off[i]) > db[i], n                     # loaded: sag plus a whole deadband
    assert ctl.ifpc.lead == pytest.approx(servo_chain_delay_s(hw))


# -- the hands' base from the encoders -----------------------------------------------------------
def hand_error_with_leg_error(hand_base: str) -> float:
    """Hand error (m) at the end of 1.2 s of hand circles when the support leg's encoders read
    10 mrad off its reference in the knee and ankle (a tracking error), through those angles."""
    model = IfpcModel.from_urdf(hsrv_description.urdf_path())
    leg, up = ifpc_start_pose()
    ctl = IfpcController(model, IfpcParams(hand_base=hand_base, scenario=EllipseScenario(hand_start=0.1)))
    ctl.reset(leg, up)
    err = np.zeros(12)
    err[[9, 10]] = 0.01                                   # RKneePitch, RAnklePitch (support leg)
    cmd = up.copy()
    for k in range(1, 1301):
        out = ctl.update(k * 1e-3, {"upper_q_commanded": cmd, "leg_q": ctl.leg_q + err})
        if k % 20 == 0:
            cmd = out.upper_q_target.copy()
    arms = ctl.upper_home.copy()
    arms[ctl._arm_u] = ctl.arm_q
    got = ctl.hands_for(ctl.leg_q + err, arms)
    return max(float(np.linalg.norm(got[s] - out.diag["hand_des"][s])) for s in got)


def test_hands_take_up_the_legs_tracking_error():
    assert hand_error_with_leg_error("measured") < 0.5e-3
    assert hand_error_with_leg_error("reference") > 1.0e-3
