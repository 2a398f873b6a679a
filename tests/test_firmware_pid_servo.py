"""Joint PID -> duty (anti-windup, clipping) and the Atmega's angle -> pulse mapping."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_py.joint_pid import JointPid, MotorParams, PidGains
from firmware_py.model import UPPER_JOINTS, nominal_model
from firmware_py.servo_map import ServoMapper, ServoTable


@pytest.fixture(scope="module")
def hw():
    return nominal_model().hardware


def _simulate(pid: JointPid, motor: MotorParams, target: np.ndarray, seconds: float,
              load_nm: np.ndarray, inertia: float = 0.006, q0: np.ndarray | None = None):
    """Geared DC motor (datasheet model, current limit as torque limit) on an inertia with a
    constant load torque; encoder feedback one period late, as over the bus."""
    dt = pid.dt
    q = np.zeros(12) if q0 is None else q0.copy()
    w = np.zeros(12)
    duty = np.zeros(12)
    hist = []
    for _ in range(int(seconds / dt)):
        meas = q.copy()
        tau = motor.gear * motor.efficiency * motor.kt * (duty * motor.supply_v - motor.ke * motor.gear * w) / motor.resistance
        tau = np.clip(tau, -motor.torque_limit, motor.torque_limit)
        w += (tau - load_nm) / inertia * dt
        q += w * dt
        duty = pid.update(target, meas)
        hist.append(q.copy())
    return np.array(hist)


def test_motor_inverse_model(hw):
    m = MotorParams.from_hardware(hw)
    tau = np.linspace(-2, 2, 12)
    d = m.duty_for_torque(tau)
    back = m.gear * m.efficiency * m.kt * (d * m.supply_v) / m.resistance
    np.testing.assert_allclose(back, tau)
    w = np.full(12, 1.5)
    d2 = m.duty_for_torque(np.zeros(12), w)
    np.testing.assert_allclose(d2 * m.supply_v, m.ke * m.gear * w)   # cancels the back-EMF


def test_pid_tracks_a_step_against_a_load(hw):
    m = MotorParams.from_hardware(hw)
    pid = JointPid(m)
    target = np.full(12, 0.2)
    load = np.full(12, 1.5)  # a stance knee's worth of gravity torque
    hist = _simulate(pid, m, target, 1.5, load)
    assert np.max(np.abs(hist[-1] - target)) < 2e-3      # integral removes the load's offset
    assert np.max(hist[:, 0]) < 0.2 * 1.3                 # overshoot bounded


def test_duty_is_clipped_and_integrator_does_not_wind_up(hw):
    m = MotorParams.from_hardware(hw)
    pid = JointPid(m, PidGains(ki=400.0, i_limit=3.0))
    duties = [pid.update(np.full(12, 3.0), np.zeros(12)) for _ in range(2000)]  # unreachable
    assert np.max(np.abs(duties)) <= 1.0
    assert np.all(pid.integral < 0.5)      # frozen while saturated, not at its 3 N m bound
    # once the error reverses, the duty reverses at once
    d = pid.update(np.zeros(12), np.full(12, 0.1))
    assert np.all(d < 0)


def test_torque_feedforward_adds(hw):
    m = MotorParams.from_hardware(hw)
    pid = JointPid(m, PidGains(ki=0.0))
    d0 = pid.update(np.zeros(12), np.zeros(12))
    d1 = pid.update(np.zeros(12), np.zeros(12), tau_ff=np.full(12, 1.0))
    np.testing.assert_allclose(d1 - d0, m.duty_for_torque(np.full(12, 1.0)))


def test_servo_pulse_mapping_trims_and_limits(hw):
    tb = ServoTable.from_hardware(hw)
    zero = tb.angle_to_pulse(np.zeros(16))
    np.testing.assert_array_equal(zero, np.rint(1500 + tb.trim_us))
    a = np.full(16, 0.1)
    p = tb.angle_to_pulse(a)
    np.testing.assert_allclose(p, np.rint(1500 + tb.trim_us + tb.direction * tb.us_per_rad * 0.1))
    # direction: mirrored right shoulder moves the other way
    i_l, i_r = UPPER_JOINTS.index("LShoulderPitch"), UPPER_JOINTS.index("RShoulderPitch")
    assert (p[i_l] - zero[i_l]) * (p[i_r] - zero[i_r]) < 0 or tb.direction[i_l] == tb.direction[i_r]
    # range clamp: a huge angle stops at the joint limit and inside 500..2500 us
    big = tb.angle_to_pulse(np.full(16, 10.0))
    assert np.all((big >= 500) & (big <= 2500))
    edge = np.where(tb.direction > 0, tb.pulse_max_us, tb.pulse_min_us)
    expect = np.minimum(tb.max_rad, (edge - tb.centre_us - tb.trim_us) / (tb.direction * tb.us_per_rad))
    np.testing.assert_allclose(tb.pulse_to_angle(big), expect, atol=1.0 / 573)


def test_servo_rate_limit(hw):
    tb = ServoTable.from_hardware(hw)
    sm = ServoMapper(tb, np.zeros(16))
    step = tb.speed_rad_s * tb.frame_period_s
    _, a = sm.update(np.full(16, 0.5))
    np.testing.assert_allclose(a, np.minimum(step, np.minimum(0.5, tb.max_rad)))
    assert sm.rate_limited_frames == 1
    for _ in range(10):
        _, a = sm.update(np.full(16, 0.5))
    np.testing.assert_allclose(a, np.clip(0.5, tb.min_rad, tb.max_rad))
    with pytest.raises(ValueError):
        sm.update(np.zeros(3))


def test_servo_calibration_argument_names_the_shipped_table_the_datasheet_or_a_file(tmp_path) -> None:
    import subprocess
    import sys

    from firmware_py.servo_map import CALIBRATION_PATH, calibration_from_arg
    assert calibration_from_arg(None) == CALIBRATION_PATH and calibration_from_arg("datasheet") is None
    with pytest.raises(ValueError, match="not found"):
        calibration_from_arg(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"robot": "x"}')
    with pytest.raises(ValueError, match="trim_us"):
        calibration_from_arg(str(bad))
    run = subprocess.run([sys.executable, "-m", "tools.cli", "run", "stand", "--servo-calibration", str(bad),
                          "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "trim_us" in run.stderr
