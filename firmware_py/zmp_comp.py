"""Online ZMP compensation by the upper body as an inverted pendulum (paper section 3, eq. 24).

Every control period T the PC104 solves eq. 24 for the upper-body angle that moves the measured
ZMP onto the pre-designed one: pitch (WaistPitch) for the x error, roll (WaistRoll) for y.
theta_dot and theta_ddot are backward differences over T, so eq. 24 becomes a cubic in the
unknown, solved by Cardano's formula (firmware_py.cubic); the real root of least magnitude is
taken (the smallest motion that does it).

How this reads the paper (documented because the paper leaves it open):
- theta is "an incremental angle in sampling time T": each period solves for the increment
  delta_k of the compensation angle, relative to the current posture (alpha_k = alpha + theta_{k-1}),
  and theta_k = theta_{k-1} + delta_k. The measured ZMP already contains the effect of
  theta_{k-1}, so this is what makes the loop remove a constant error (integral action).
- Delta x and Delta z (eqs. 17, 18) are measured from the current posture, i.e. without the
  constant terms l sin(alpha) and l (cos(alpha) - 1): with those the equation has no solution
  theta = 0 at zero error and would drive the body upright whatever the ZMP.
- Eq. 7 asks the next sample to remove the whole error. With a 1 ms period and an RC servo that
  takes tens of ms that is a deadbeat integrator and oscillates, so each period aims at the
  fraction T / tau of the error (tau = `time_constant_s`); the weights then scale the loop gain
  as in the paper (a smaller weight credits the pendulum with less moment and so moves more).
- The dynamic terms (M_a, M_b1) scale with 1/T^2: at T = 1 ms they outweigh gravity by
  (l_u + z_o) / (g T^2) ~ 3e4, and a controller that leans on them diverges (the paper's remark
  after eq. 21). So w_a is tiny by default; the cubic is then nearly degenerate and the solver's
  quadratic/linear branch is what runs.
- How slow: leaning the upper body first moves the ZMP the wrong way (its acceleration pushes
  the ground, the -m z x'' term of eq. 2), a right-half-plane zero of the ZMP response at about
  sqrt(g / (height of the upper-body COM)) ~ 6 rad/s here. The loop's crossover 1/(w_g tau) must
  stay well below it: tau = 0.7 s by default. Measured in-process on the PyBullet plant
  (tilt-board, 5 deg, lean at the hips, desired ZMP at the feet centre): tau 0.7-1.0 s gives
  0.35-0.5 mm RMS x error from 1 s after the tilt (18 mm without compensation); tau <= 0.5 s
  oscillates or falls. The error is low-passed (3 Hz: the board's start jerks the ZMP for
  ~0.1 s) and theta's rate bounded (1 rad/s).
- theta is clamped to [-theta_max, theta_max] (default 0.5 rad, inside the waist servo limits
  of hsrv_hardware.json, +-0.6 pitch, +-0.4 roll: roll uses its own clamp), with anti-windup.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_py.cubic import least_magnitude_real_root
from firmware_py.model import GRAVITY, PendulumParams


@dataclass
class CompensatorConfig:
    """Tuning of one axis. Weights 0 < w < 1 as in eq. 22."""

    period_s: float = 0.001          # T, the PC104 control period
    w_g: float = 0.8                 # weight of the gravity moment M_b0
    w_a: float = 1e-6                # weight of the dynamic moments M_a, M_b1 (see module doc)
    time_constant_s: float = 0.7     # tau: fraction T/tau of the error removed per period
    theta_max_rad: float = 0.5       # clamp of the compensation angle (COM tilt, rad)
    error_limit_m: float = 0.05      # ZMP errors beyond this are clipped (outliers, lift-off)
    error_filter_hz: float | None = 3.0  # first-order low-pass on the ZMP error (None: off)
    rate_limit_rad_s: float | None = 1.0  # bound on d theta / dt (None: off)

    @classmethod
    def for_motion(cls, motion: str, **overrides) -> "CompensatorConfig":
        """Settings tuned in-process on the PyBullet plant (hip pivot for x, waist roll for y):
        "stand" (tilt-board with the pre-designed ZMP 15 mm behind the sole centre: tau 0.5 s,
        0.6 Hz error filter, ~0.6-1.7 mm RMS after the tilt; a 3 Hz filter lets the loop ring
        with the ZMP's reaction to the lean, and it falls) and
        "walk" (20 steps: tau 1.0 s, 0.5 Hz filter, so only the slow ZMP bias is compensated and
        not the plan's step-to-step swings; a 1 Hz filter already fell at the 5th step)."""
        table = {"stand": dict(time_constant_s=0.5, error_filter_hz=0.6),
                 "walk": dict(time_constant_s=1.0, error_filter_hz=0.5)}
        if motion not in table:
            raise ValueError(f"motion must be one of {sorted(table)}, got {motion!r}")
        return cls(**{**table[motion], **overrides})

    def __post_init__(self) -> None:
        if not (0.0 < self.w_g < 1.0 and 0.0 < self.w_a < 1.0):
            raise ValueError(f"weights must satisfy 0 < w < 1 (eq. 22), got w_g={self.w_g}, w_a={self.w_a}")
        if self.period_s <= 0 or self.time_constant_s < self.period_s or self.theta_max_rad <= 0:
            raise ValueError("period_s > 0, time_constant_s >= period_s and theta_max_rad > 0 required")
        if (self.error_filter_hz is not None and self.error_filter_hz <= 0) or (
                self.rate_limit_rad_s is not None and self.rate_limit_rad_s <= 0):
            raise ValueError("error_filter_hz and rate_limit_rad_s must be > 0 (or None)")


def eq24_cubic(pend: PendulumParams, alpha: float, prev_increment: float, e: float,
               M_A: float, M_B: float, w_g: float, w_a: float, T: float) -> tuple[float, float, float, float]:
    """Coefficients (c3, c2, c1, c0) of eq. 24 as a cubic in the increment d = theta_k - theta_{k-1}.

    Backward differences of the angle: theta_dot = d / T and
    theta_ddot = (theta_k - 2 theta_{k-1} + theta_{k-2}) / T^2 = (d - p) / T^2, p = prev_increment.
    alpha: current tilt of the upper-body COM (rad); e: ZMP error to remove (m);
    M_A = sum m (z'' + g) (N), M_B = M_A * x_ZMP (N m) about the waist joint (eq. 8).
    Expanded by hand from eqs. 19-24 (checked against the paper's form in the tests):
      M_a  = -K [-s h p + (s h - c h p) d + 2 c h d^2]
      M_b0 =  K g (c d - s/2 d^2)
      M_b1 = -K [l (-h p + h d - h p d^2 / 2 + 3/2 h d^3) + z_o (-c h p + (c h + s h p) d - 2 s h d^2)]
    with K = m_u l_u, h = 1/T^2, s, c = sin, cos(alpha); eq. 24: a w_a M_a + b (w_g M_b0 + w_a M_b1) = c_.
    """
    K = pend.m_u * pend.l_u
    l, zo = pend.l_u, pend.z_o
    s, c = math.sin(alpha), math.cos(alpha)
    h = 1.0 / (T * T)
    p = prev_increment
    a = -e * M_A - M_B
    b = M_A
    rhs = e * M_A * M_A
    c0 = a * w_a * K * s * h * p + b * w_a * K * h * p * (l + zo * c) - rhs
    c1 = -a * w_a * K * (s * h - c * h * p) + b * (w_g * K * GRAVITY * c - w_a * K * (l * h + zo * (c * h + s * h * p)))
    c2 = -2.0 * a * w_a * K * c * h + b * (-0.5 * w_g * K * GRAVITY * s + w_a * K * (0.5 * l * h * p + 2.0 * zo * s * h))
    c3 = -1.5 * b * w_a * K * l * h
    return c3, c2, c1, c0


@dataclass
class AxisCompensator:
    """Compensation angle for one axis (pitch: x error, roll: y error); call update() every T."""

    pend: PendulumParams
    config: CompensatorConfig = field(default_factory=CompensatorConfig)
    theta: float = 0.0            # current compensation (COM tilt, rad)
    last_increment: float = 0.0
    saturated: bool = False
    error_filtered: float | None = None   # low-passed ZMP error (m)

    def reset(self) -> None:
        self.theta = 0.0
        self.last_increment = 0.0
        self.saturated = False
        self.error_filtered = None

    def update(self, zmp_des: float, zmp_meas: float, force_n: float, waist_offset: float = 0.0) -> float:
        """One period: returns the new compensation angle theta (COM tilt, rad).

        zmp_des, zmp_meas: ZMP (m) on this axis in the feet frame; force_n: total vertical force
        (N, the FSR sum; M_A); waist_offset: the waist joint's coordinate on this axis in the same
        frame (M_B is taken about it, as in eq. 8).
        """
        cfg = self.config
        if not (math.isfinite(zmp_des) and math.isfinite(zmp_meas)) or force_n <= 0.0:
            return self.theta  # no information: hold
        T = cfg.period_s
        lim_e = cfg.error_limit_m
        e = zmp_des - zmp_meas               # clamps written out: max(-L, min(L, x)), same values
        e = e if e < lim_e else lim_e
        e = e if e > -lim_e else -lim_e
        if cfg.error_filter_hz is not None:
            ef = self.error_filtered
            if ef is None:
                ef = e
            a = T / (T + 1.0 / (2.0 * math.pi * cfg.error_filter_hz))
            ef += a * (e - ef)
            self.error_filtered = e = ef
        e_step = e * T / cfg.time_constant_s
        M_A = force_n
        M_B = M_A * (zmp_meas - waist_offset)
        theta = self.theta
        d = least_magnitude_real_root(*eq24_cubic(self.pend, self.pend.alpha + theta, self.last_increment,
                                                  e_step, M_A, M_B, cfg.w_g, cfg.w_a, T))
        if d is None or not math.isfinite(d):
            d = 0.0
        if cfg.rate_limit_rad_s is not None:
            dmax = cfg.rate_limit_rad_s * T
            d = d if d < dmax else dmax
            d = d if d > -dmax else -dmax
        new = theta + d
        lim = cfg.theta_max_rad
        self.saturated = abs(new) > lim
        new = new if new < lim else lim       # anti-windup: the state never leaves the clamp
        new = new if new > -lim else -lim
        self.last_increment = new - theta
        self.theta = new
        return new

    @property
    def joint_angle(self) -> float:
        """The waist joint offset (rad) that realises theta (URDF sign convention)."""
        return self.pend.joint_sign * self.theta


class ZmpCompensator:
    """Both axes: pitch from the x error, roll from the y error. Joint offsets for the waist."""

    def __init__(self, pend_pitch: PendulumParams, pend_roll: PendulumParams,
                 config_pitch: CompensatorConfig | None = None,
                 config_roll: CompensatorConfig | None = None) -> None:
        self.pitch = AxisCompensator(pend_pitch, config_pitch or CompensatorConfig())
        self.roll = AxisCompensator(pend_roll, config_roll or CompensatorConfig(theta_max_rad=0.35))

    @classmethod
    def from_model(cls, model, **config) -> "ZmpCompensator":
        """Pendulum parameters from the firmware model (standing pose); config kwargs apply to both."""
        cp = CompensatorConfig(**config)
        cr = CompensatorConfig(**{"theta_max_rad": 0.35, **config})
        return cls(model.upper_body_pendulum("pitch"), model.upper_body_pendulum("roll"), cp, cr)

    def reset(self) -> None:
        self.pitch.reset()
        self.roll.reset()

    def update(self, zmp_des_xy: np.ndarray, zmp_meas_xy: np.ndarray, force_n: float,
               waist_xy: np.ndarray | None = None) -> tuple[float, float]:
        """One period; returns (WaistPitch offset, WaistRoll offset) in rad, URDF signs."""
        w = (0.0, 0.0) if waist_xy is None else waist_xy
        self.pitch.update(float(zmp_des_xy[0]), float(zmp_meas_xy[0]), force_n, float(w[0]))
        self.roll.update(float(zmp_des_xy[1]), float(zmp_meas_xy[1]), force_n, float(w[1]))
        return self.pitch.joint_angle, self.roll.joint_angle
