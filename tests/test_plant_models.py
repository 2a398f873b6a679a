"""Plant hardware models in isolation (no PyBullet world, no bus): motor, encoder, servo, FSR, IMU."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hsrv_description
from plant.dc_motor import DcMotorBank, Encoder
from plant.fsr import FsrBoard, divider_fraction, nominal_counts_to_force
from plant.imu import Imu
from plant.params import make_params
from plant.servo import SLOT_TICKS, ServoBank

G = 9.81


@pytest.fixture(scope="module")
def nominal():
    return make_params(0, spread=False)


# ---- DC motor --------------------------------------------------------------------------------
def _law(p, v, omega):
    """tau = N eta Kt (V - Ke N omega) / R with the driver current limit and gearbox limit."""
    i = np.clip((v - p.ke * p.n * omega) / p.r, -p.i_max, p.i_max)
    return np.clip(p.n * p.eta * p.kt * i, -p.tau_max, p.tau_max)


def test_motor_torque_law_with_back_emf(nominal):
    p = nominal.dc
    m = DcMotorBank(p)
    duty = np.linspace(-0.6, 0.6, 12)
    omega = np.linspace(2.0, -2.0, 12)
    m.set_duty(duty)
    tau = m.torque(omega)
    assert np.allclose(tau, _law(p, duty * p.v_supply, omega))
    # back-EMF: at the same duty, turning forward gives less torque than standing still
    m.set_duty(np.full(12, 0.3))
    assert np.all(m.torque(np.full(12, 1.0)) < m.torque(np.zeros(12)))
    # no-load speed: torque vanishes at omega = V / (Ke N)
    w0 = 0.3 * p.v_supply / (p.ke * p.n)
    assert np.allclose(m.torque(w0), 0.0, atol=1e-12)


def test_motor_current_and_torque_limits(nominal):
    p = nominal.dc
    m = DcMotorBank(p)
    m.set_duty(np.ones(12))
    tau = m.torque(np.zeros(12))
    assert np.all(np.abs(m.current) <= p.i_max + 1e-12)
    assert np.allclose(tau, np.minimum(p.n * p.eta * p.kt * p.i_max, p.tau_max))
    strong = dataclasses.replace(p, i_max=p.i_max * 10)
    m2 = DcMotorBank(strong)
    m2.set_duty(-np.ones(12))
    assert np.allclose(m2.torque(np.zeros(12)), -p.tau_max)
    m.set_duty(np.full(12, 7.0))          # out-of-range duty is clipped, not amplified
    assert np.allclose(m.duty, 1.0)


def test_motor_brake_coast_and_clear(nominal):
    p = nominal.dc
    m = DcMotorBank(p)
    m.set_duty(np.full(12, 0.5))
    omega = np.full(12, 0.8)
    m.set_safe("brake")
    tau_b = m.torque(omega)
    assert np.allclose(tau_b, _law(p, 0.0, omega))
    assert np.all(tau_b < 0)                 # shorted windings oppose the motion
    m.set_safe("coast")
    assert np.allclose(m.torque(omega), 0.0)
    m.set_duty(np.full(12, 0.5))             # a duty command clears the safe mode
    assert np.allclose(m.torque(omega), _law(p, 0.5 * p.v_supply, omega))
    m.set_duty(np.full(12, 0.5), enable=False)
    assert np.allclose(m.torque(omega), 0.0)
    with pytest.raises(ValueError):
        m.set_safe("explode")


def test_encoder_quantisation(nominal):
    enc = Encoder(nominal.dc.counts_per_rev)
    step = 2 * np.pi / nominal.dc.counts_per_rev[0]
    q = np.linspace(-1.3, 1.7, 12) + 0.37 * step
    r = enc.read(q)
    assert np.all(np.abs(r - q) <= step / 2 + 1e-12)
    assert np.allclose(np.round(r / step), r / step)
    # a motion smaller than half a count is invisible, one count is seen
    assert np.allclose(enc.read(r + 0.3 * step), r)
    assert np.allclose(enc.read(r + step) - r, step)


# ---- RC servo --------------------------------------------------------------------------------
def _servo(nominal):
    return ServoBank(nominal.servo, np.zeros(16))


def _pulse_for(p, q):
    return p.centre_us + p.trim_us + p.direction * p.us_per_rad * q


def test_servo_pulse_mapping(nominal):
    p = nominal.servo
    s = _servo(nominal)
    q = np.clip(np.full(16, 0.3), p.q_min, p.q_max)
    assert np.allclose(s.pulse_to_angle(_pulse_for(p, q)), q)
    assert np.allclose(s.pulse_to_angle(p.centre_us + p.trim_us), 0.0)
    assert np.all(s.pulse_to_angle(np.full(16, 2500.0)) <= p.q_max)


def test_servo_latches_once_per_slot(nominal):
    p = nominal.servo
    s = _servo(nominal)
    a = _pulse_for(p, np.full(16, 0.05))
    b = _pulse_for(p, np.full(16, 0.10))
    s.latch(a, tick=3)
    assert np.allclose(s.target, s.pulse_to_angle(a))
    s.latch(b, tick=5)                          # same 20 ms slot: must wait
    for t in range(6, SLOT_TICKS):
        s.on_tick(t)
        assert np.allclose(s.target, s.pulse_to_angle(a))
    s.on_tick(SLOT_TICKS)
    assert np.allclose(s.target, s.pulse_to_angle(b))
    assert s.latches == 2


def _simulate(s, inertia, ticks, dt=0.001):
    q = np.zeros(16)
    w = np.zeros(16)
    qs, ws = [], []
    for _ in range(ticks):
        tau = s.torque(q, w)
        w = w + dt * tau / inertia
        q = q + dt * w
        qs.append(q.copy())
        ws.append(w.copy())
    return np.array(qs), np.array(ws)


def test_servo_speed_limit_and_tracking(nominal):
    p = nominal.servo
    s = _servo(nominal)
    target = np.clip(np.full(16, 1.0), p.q_min, p.q_max)
    s.latch(_pulse_for(p, target), tick=0)
    qs, ws = _simulate(s, inertia=2e-3, ticks=1500)
    assert np.all(np.abs(ws) <= p.speed * 1.001)           # never faster than 60 deg / 0.16 s
    far = target > 0.35
    assert np.all(np.abs(ws).max(axis=0)[far] > 0.9 * p.speed[far])  # and reaches the rated speed
    db = p.deadband_us / p.us_per_rad
    assert np.all(np.abs(qs[-1] - target) <= db + 0.01)    # settles within the deadband


def test_servo_hold_and_limp(nominal):
    p = nominal.servo
    s = _servo(nominal)
    s.latch(_pulse_for(p, np.clip(np.full(16, 0.2), p.q_min, p.q_max)), tick=0)
    s.set_safe("hold")
    held = s.target.copy()
    tau = s.torque(np.zeros(16), np.zeros(16))
    assert np.all(np.sign(tau[held > 0.05]) > 0)            # still drives toward the last target
    s.set_safe("limp")
    assert np.allclose(s.torque(np.full(16, 0.3), np.full(16, 1.0)), 0.0)
    s.latch(_pulse_for(p, np.zeros(16)), tick=40)           # a pulse clears the safe mode
    assert s.mode == 0 and not np.allclose(s.torque(np.full(16, 0.3), np.zeros(16)), 0.0)


# ---- FSR -------------------------------------------------------------------------------------
def _quiet_board(params):
    f = dataclasses.replace(params.fsr, noise_counts=0.0)
    return FsrBoard(f, np.random.default_rng(0))


def test_fsr_chain_monotone_and_inverse(nominal):
    f = np.linspace(0.0, 60.0, 400)
    v = divider_fraction(f, nominal.fsr)
    assert np.all(np.diff(v) > 0)
    counts = np.rint(v * nominal.fsr.adc_max)
    back = nominal_counts_to_force(counts, hsrv_description.load_hardware()["fsr"])
    sel = (f > 1.0) & (f < 40.0)
    assert np.all(np.abs(back[sel] - f[sel]) / f[sel] < 0.03)   # one count is < 3 % of force here


def test_fsr_divider_does_not_saturate_at_robot_loads(nominal):
    mass = hsrv_description.load_hardware()["robot"]["total_mass_kg"]
    per_pad_single = mass * G / 4
    board = _quiet_board(nominal)
    c = board.counts(np.array([per_pad_single / 2, per_pad_single, 2 * per_pad_single, 3 * per_pad_single] * 2))
    assert np.all(c < nominal.fsr.adc_max - 50)
    assert np.all(np.diff(c[:4]) > 30)                      # still resolves load changes
    # the common 10 kohm divider would: single support already in the top 7 % of the range
    ten_k = dataclasses.replace(nominal.fsr, divider=10_000.0)
    assert divider_fraction(np.array([per_pad_single]), ten_k)[0] > 0.93


def test_fsr_spread_seeded_and_bounded():
    a, b, c = make_params(3), make_params(3), make_params(4)
    assert np.array_equal(a.fsr.gain, b.fsr.gain)
    assert not np.array_equal(a.fsr.gain, c.fsr.gain)
    spread = hsrv_description.load_hardware()["fsr"]["gain_spread"]
    assert np.all(np.abs(a.fsr.gain - 1) <= spread)
    assert np.allclose(make_params(3, fsr_gain=1.2).fsr.gain, 1.2 * a.fsr.gain)
    na = FsrBoard(a.fsr, a.rng_fsr).counts(np.full(8, 5.0))
    nb = FsrBoard(b.fsr, b.rng_fsr).counts(np.full(8, 5.0))
    assert np.array_equal(na, nb)


def test_fsr_hysteresis_and_noise(nominal):
    board = _quiet_board(nominal)
    up = [board.update(np.full(8, f)) or board.counts(np.full(8, f))[0] for f in np.linspace(0, 12, 50)]
    down = [board.update(np.full(8, f)) or board.counts(np.full(8, f))[0] for f in np.linspace(12, 0, 50)]
    mid_up, mid_down = up[25], down[24]                     # same force (~6 N) both ways
    assert mid_down > mid_up                                # unloading reads high
    p = make_params(1, spread=False)
    noisy = FsrBoard(p.fsr, p.rng_fsr)
    samples = np.array([noisy.counts(np.full(8, 5.0)) for _ in range(400)])
    assert 0.2 < samples.std() < 1.5


# ---- IMU -------------------------------------------------------------------------------------
def test_imu_at_rest_reads_plus_g():
    p = make_params(5)
    imu = Imu(p.imu, p.rng_imu, 0.001)
    acc, gyr = [], []
    for _ in range(500):
        imu.sample(np.eye(3), np.zeros(3), np.zeros(3))
        g, a = imu.read()
        acc.append(a)
        gyr.append(g)
    acc, gyr = np.array(acc).mean(axis=0), np.array(gyr).mean(axis=0)
    assert abs(acc[2] - G) < 0.1 and np.all(np.abs(acc[:2]) < 0.1)
    assert np.allclose(gyr, p.imu.gyro_bias, atol=0.002)
    # tilted by 90 deg about x: gravity shows on the torso's y axis
    rot = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    imu.sample(rot, np.zeros(3), np.zeros(3))
    _, a = imu.read()
    assert abs(a[1] - G) < 0.2 and abs(a[2]) < 0.2


def test_kinematic_servos_move_at_no_load_speed_and_stop_in_the_deadband(nominal):
    """ServoBank(kinematic=...): those servos get no torque row; advance() moves them at the
    no-load speed of the torque-speed line and stops them in the deadband; limp freezes them."""
    p = nominal.servo
    kin = (8, 9, 14, 15)
    s = ServoBank(p, np.zeros(16), kinematic=kin)
    assert len(s.torque_list([0.0] * 12, [0.0] * 12)) == 12
    target = np.clip(np.full(16, 1.0), p.q_min, p.q_max)
    s.latch(_pulse_for(p, target), tick=0)
    qs = np.array([s.advance(0.001)[0] for _ in range(600)])
    k = list(kin)
    rate = np.abs(np.diff(np.vstack([np.zeros(4), qs]), axis=0)) / 0.001
    assert np.all(rate <= p.speed[k] * (1 + 1e-12))
    far = target[k] > 0.35
    assert np.all(rate.max(axis=0)[far] > 0.99 * p.speed[k][far])
    db = p.deadband_us[k] / p.us_per_rad[k]
    assert np.all(np.abs(qs[-1] - target[k]) <= db + 1e-12) and np.all(np.abs(qs[-1] - target[k]) > 0.5 * db)
    assert np.allclose(s.advance(0.001)[1], 0.0)                     # settled: at rest
    s.latch(_pulse_for(p, np.zeros(16)), tick=1000)
    s.set_safe("limp")
    before = s.kin_q[:]
    assert s.advance(0.001)[0] == before                             # limp: nothing moves them
    with pytest.raises(ValueError, match="kinematic"):
        ServoBank(p, np.zeros(16), kinematic=(3, 3))
