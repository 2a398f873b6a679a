"""Upper-body RC servos: 50 Hz pulse latch, pulse -> target angle, internal position loop.

An RC servo reads one pulse per 20 ms frame; this model latches at most one pulse per 20 ms
slot (tick // 20): the first pulse of a slot acts at once, a later one in the same slot waits
for the next slot. Target angle from the pulse:
    q_target = direction * (pulse - centre - trim) / us_per_rad, clipped to the joint limits
Internal loop: a proportional drive with deadband into a small geared DC motor,
    drive = clip(kp * e', +-1), e' = sign(e) max(|e| - deadband, 0), deadband = deadband_us / us_per_rad
    (continuous at the band edge: a jump there makes the servo hunt against the body's modes)
    tau   = tau_max * drive - (tau_max / speed) * omega
clipped to +-tau_max (the servo's current limit), so the stall torque is tau_max and the no-load
speed is `speed` (the 0.16 s / 60 deg rating): the torque-speed line of the servo's own motor
gives both limits. Inside the deadband the bridge brakes (only the damping term acts).
RC servos report no position.
Safe modes: 'hold' keeps driving to the last target; 'limp' cuts the motor (zero torque).
"""
from __future__ import annotations

import numpy as np

from plant.params import ServoParams

SLOT_TICKS = 20   # 20 ms frame at 1 ms ticks
RUN, HOLD, LIMP = 0, 1, 2


class ServoBank:
    """The 16 upper-body servos."""

    def __init__(self, p: ServoParams, q0: np.ndarray) -> None:
        self.p = p
        self.target = np.clip(np.asarray(q0, dtype=float).copy(), p.q_min, p.q_max)
        self._target = self.target.tolist()
        self.mode = RUN
        self._pending: np.ndarray | None = None
        self._last_slot = -1
        self._db = p.deadband_us / p.us_per_rad
        self._damp = p.tau_max / p.speed
        self._tau_lo = -p.tau_max
        self._f = list(zip(self._db.tolist(), p.kp.tolist(), p.tau_max.tolist(), self._damp.tolist(),
                           self._tau_lo.tolist()))
        self.latches = 0       # pulses actually taken by the servos (for tests and status)

    def pulse_to_angle(self, pulses_us: np.ndarray) -> np.ndarray:
        """Target angle (rad) each servo drives to for these pulse widths (us)."""
        p = self.p
        pw = np.clip(np.nan_to_num(np.asarray(pulses_us, dtype=float), nan=1500.0), p.pulse_min_us, p.pulse_max_us)
        q = p.direction * (pw - p.centre_us - p.trim_us) / p.us_per_rad
        return np.clip(q, p.q_min, p.q_max)

    def latch(self, pulses_us: np.ndarray, tick: int) -> None:
        """Offer one set of pulses at this tick; a slot already used keeps it pending."""
        pw = np.asarray(pulses_us, dtype=float)
        if pw.shape != self.target.shape:
            raise ValueError(f"pulses must have shape {self.target.shape}, got {pw.shape}")
        self.mode = RUN
        slot = tick // SLOT_TICKS
        if slot != self._last_slot:
            self._take(pw, slot)
        else:
            self._pending = pw.copy()

    def _take(self, pw: np.ndarray, slot: int) -> None:
        self.target = self.pulse_to_angle(pw)
        self._target = self.target.tolist()
        self._last_slot = slot
        self._pending = None
        self.latches += 1

    def on_tick(self, tick: int) -> None:
        """Start of a tick: a pending pulse is taken when its slot has come."""
        if self._pending is not None and self.mode == RUN:
            slot = tick // SLOT_TICKS
            if slot != self._last_slot:
                self._take(self._pending, slot)

    def set_safe(self, mode: str) -> None:
        """'hold' (keep the last target) or 'limp' (no torque); cleared by latch."""
        if mode == "hold":
            self.mode = HOLD
        elif mode == "limp":
            self.mode = LIMP
        else:
            raise ValueError(f"servo safe mode must be 'hold' or 'limp', got {mode!r}")
        self._pending = None

    def torque(self, q: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Servo output torques (N m) for the true joint angles and rates."""
        if self.mode == LIMP:
            return np.zeros_like(q)
        p = self.p
        e = self.target - q
        e = np.sign(e) * np.maximum(np.abs(e) - self._db, 0.0)
        drive = np.minimum(np.maximum(p.kp * e, -1.0), 1.0)
        return np.minimum(np.maximum(p.tau_max * drive - self._damp * omega, self._tau_lo), p.tau_max)

    def torque_list(self, q: list[float], omega: list[float]) -> list[float]:
        """torque() on plain floats in the same operation order (same numbers), for the tick."""
        if self.mode == LIMP:
            return [0.0] * len(q)
        out = []
        for tg, x, w, (db, kp, tmax, damp, tlo) in zip(self._target, q, omega, self._f):
            e = tg - x
            m = abs(e) - db
            if m > 0.0:                          # outside the deadband: sign(e) (|e| - db)
                d = kp * (m if e > 0.0 else -m)
                d = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)
                t = tmax * d - damp * w
            else:                                # inside the deadband: only the damping (NaN stays NaN)
                t = -damp * w if m == m else m
            out.append(tmax if t > tmax else (tlo if t < tlo else t))
        return out
