"""PC104 joint servo: 12 PIDs on joint angle -> torque -> PWM duty for the DC motors.

The loop closes on the encoder angle every 1 ms. The PID works in joint torque (N m) so its
gains are physical; the datasheet motor model of hsrv_hardware.json turns the torque into a duty
(tau = N eta Kt (V d - Ke N omega) / R, solved for d), optionally with back-EMF compensation
(off by default: the back-EMF is the motor's own damping, about 1.1 N m s/rad at the joint here)
and an optional torque feedforward (e.g. gravity). Anti-windup by conditional integration: the
integrator does not grow while the duty is saturated in the direction of the error, and is
bounded by i_limit. Duty clipped to [-1, 1]. Derivative on the measurement, low-pass filtered
(no kick on target steps).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_py.model import LEG_JOINTS


@dataclass(frozen=True)
class MotorParams:
    """Datasheet DC motor + gear, vectors (12,) in DBC leg order."""

    supply_v: np.ndarray
    kt: np.ndarray
    ke: np.ndarray
    resistance: np.ndarray
    gear: np.ndarray
    efficiency: np.ndarray
    torque_limit: np.ndarray

    @classmethod
    def from_hardware(cls, hw: dict) -> "MotorParams":
        rows = [hw["dc_motors"][n] for n in LEG_JOINTS]
        get = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
        return cls(supply_v=get("supply_voltage_v"), kt=get("kt_nm_per_a"), ke=get("ke_v_s_per_rad"),
                   resistance=get("resistance_ohm"), gear=get("gear_ratio"), efficiency=get("efficiency"),
                   torque_limit=get("torque_limit_nm"))

    def duty_for_torque(self, tau: np.ndarray, omega: np.ndarray | None = None) -> np.ndarray:
        """Unclipped duty giving joint torque tau (N m) at joint speed omega (rad/s; None = 0)."""
        v = tau * self.resistance / (self.gear * self.efficiency * self.kt)
        if omega is not None:
            v = v + self.ke * self.gear * omega
        return v / self.supply_v

    def stall_torque(self) -> np.ndarray:
        """Joint torque at full duty, standing still (N m), before the driver's current limit."""
        return self.gear * self.efficiency * self.kt * self.supply_v / self.resistance


@dataclass
class PidGains:
    """Per-joint gains (scalars broadcast to 12): kp N m/rad, ki N m/(rad s), kd N m s/rad;
    i_limit: bound of the integral term (N m); d_cutoff_hz: derivative low-pass."""

    kp: float | np.ndarray = 60.0
    ki: float | np.ndarray = 150.0
    kd: float | np.ndarray = 0.3
    i_limit: float | np.ndarray = 1.5
    d_cutoff_hz: float = 100.0


class JointPid:
    """12 PIDs; call update(target, measured) every period, get duties in [-1, 1]."""

    def __init__(self, motor: MotorParams, gains: PidGains | None = None, period_s: float = 0.001,
                 backemf_compensation: bool = False) -> None:
        if period_s <= 0:
            raise ValueError("period_s must be > 0")
        self.motor = motor
        self.g = gains or PidGains()
        self.dt = period_s
        self.bemf = backemf_compensation
        n = len(LEG_JOINTS)
        self.kp = np.broadcast_to(np.asarray(self.g.kp, float), (n,)).copy()
        self.ki = np.broadcast_to(np.asarray(self.g.ki, float), (n,)).copy()
        self.kd = np.broadcast_to(np.asarray(self.g.kd, float), (n,)).copy()
        self.i_limit = np.broadcast_to(np.asarray(self.g.i_limit, float), (n,)).copy()
        self._duty_per_nm = motor.duty_for_torque(np.ones(n))                 # duty per N m
        self._duty_per_rad_s = motor.ke * motor.gear / motor.supply_v         # back-EMF duty
        self._ki_dt = self.ki * self.dt
        self._inv_dt = 1.0 / self.dt
        tau_f = 1.0 / (2 * np.pi * self.g.d_cutoff_hz)
        self._d_alpha = self.dt / (tau_f + self.dt)
        self.reset()

    def forget_rate(self) -> None:
        """Start the joint-speed estimate afresh at the next update: after a gap in the encoder
        stream (stale feedback), the difference to the last reading before the gap over one period
        would be a speed many times the real one, and a kick of the D term."""
        self._last = None
        self._velocity = [0.0] * len(LEG_JOINTS)

    def reset(self, measured: np.ndarray | None = None) -> None:
        n = len(LEG_JOINTS)
        # the state as python floats: on 12 elements a loop of float arithmetic is ~3x faster than
        # the ~20 numpy operations it replaces (each costs ~1 us of call overhead), same numbers
        self._integral = [0.0] * n             # integral term, N m
        self._velocity = [0.0] * n             # filtered joint speed estimate, rad/s
        self._last = None if measured is None else np.array(measured, dtype=float).tolist()
        self._last_duty = [0.0] * n
        self._saturated = [False] * n
        # gains as lists (read at construction: change them through PidGains, not the arrays)
        self._rows = list(zip(self.kp.tolist(), self.kd.tolist(), self._ki_dt.tolist(),
                              self.i_limit.tolist(), self._duty_per_nm.tolist(),
                              np.asarray(self._duty_per_rad_s, float).tolist()))

    @property
    def integral(self) -> np.ndarray:
        """Integral terms (12,), N m."""
        return np.array(self._integral)

    @property
    def velocity(self) -> np.ndarray:
        """Filtered joint speed estimates (12,), rad/s."""
        return np.array(self._velocity)

    @property
    def last_duty(self) -> np.ndarray:
        return np.array(self._last_duty)

    @property
    def saturated(self) -> np.ndarray:
        """Joints whose duty was clipped at the last update (12,) bool."""
        return np.array(self._saturated, dtype=bool)

    def update(self, target: np.ndarray, measured: np.ndarray,
               tau_ff: np.ndarray | None = None) -> np.ndarray:
        """Duties (12,) in [-1, 1] for targets and encoder angles (rad); tau_ff (N m) optional
        (each a (12,) array or anything that broadcasts to one)."""
        return np.array(self.update_list(_as_list(target), _as_list(measured),
                                         None if tau_ff is None else _as_list(tau_ff)))

    def update_list(self, t: list[float], m: list[float], ff: list[float] | None = None) -> list[float]:
        """update() on plain lists of 12 python floats (the 1 ms path; the caller's `m` is kept).

        Element by element the same IEEE operations, in the same order, as the array form
        err = t - m; v += a ((m - m_last) / T - v); tau = kp err + I - kd v (+ tau_ff);
        duty = tau * duty_per_nm (+ bemf v); clip; conditional integration; clip I."""
        last = self._last
        vel = self._velocity
        if last is not None:
            a = self._d_alpha
            inv_dt = self._inv_dt
            vel = [v + a * ((mi - li) * inv_dt - v) for v, mi, li in zip(vel, m, last)]
            self._velocity = vel
        self._last = m
        bemf = self.bemf
        out = []
        integ = []
        sat = []
        for (kp, kd, ki_dt, ilim, dpn, dprs), tj, mj, vj, ij, fj in zip(
                self._rows, t, m, vel, self._integral, ff if ff is not None else _NO_FF):
            err = tj - mj
            tau = kp * err + ij - kd * vj
            if fj is not None:
                tau = tau + fj
            duty = tau * dpn
            if bemf:
                duty = duty + dprs * vj
            if duty > 1.0:          # np.minimum(np.maximum(duty, -1), 1); nan stays nan
                c = 1.0
            elif duty < -1.0:
                c = -1.0
            else:
                c = duty
            s = c != duty
            if not (s and (err > 0) == (duty > 0)):   # conditional integration
                ij = ij + ki_dt * err
            if ij < -ilim:
                ij = -ilim
            elif ij > ilim:
                ij = ilim
            out.append(c)
            integ.append(ij)
            sat.append(s)
        self._integral = integ
        self._saturated = sat
        self._last_duty = out
        return out


_NO_FF = (None,) * len(LEG_JOINTS)


def _as_list(x) -> list[float]:
    """(12,) python floats from an array, a sequence or a scalar (broadcast)."""
    a = np.asarray(x, dtype=float)
    if a.shape != (len(LEG_JOINTS),):
        a = np.broadcast_to(a, (len(LEG_JOINTS),))
    return a.tolist()
