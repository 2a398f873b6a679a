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
Kinematic servos (ServoBank(kinematic=...), the wrist rolls and grippers: plant/world.py says why):
no joint in PyBullet, so no load; the same latch, target, deadband and drive give the no-load
speed of the torque-speed line, omega = speed * drive (0 inside the deadband, where the bridge
brakes), integrated each tick by advance(). In 'limp' they stop where they are (with no load
nothing moves them; a real limp gripper would drop under its 30 g).
Safe modes: 'hold' keeps driving to the last target; 'limp' cuts the motor (zero torque).
"""
from __future__ import annotations

import numpy as np

from plant.params import ServoParams

SLOT_TICKS = 20   # 20 ms frame at 1 ms ticks
RUN, HOLD, LIMP = 0, 1, 2


class ServoBank:
    """The 16 upper-body servos."""

    def __init__(self, p: ServoParams, q0: np.ndarray, kinematic=()) -> None:
        """q0: (16,) rad, the start angles; kinematic: indices of the servos moved by advance()
        (no load) instead of by torque in a physics engine."""
        self.p = p
        self.target = np.clip(np.asarray(q0, dtype=float).copy(), p.q_min, p.q_max)
        n = self.target.size
        self.kin = tuple(sorted(int(i) for i in kinematic))
        if any(not 0 <= i < n for i in self.kin) or len(set(self.kin)) != len(self.kin):
            raise ValueError(f"kinematic servo indices must be distinct in 0..{n - 1}, got {kinematic!r}")
        self.dyn = tuple(i for i in range(n) if i not in self.kin)
        self.mode = RUN
        self._pending: np.ndarray | None = None
        self._last_slot = -1
        self._db = p.deadband_us / p.us_per_rad
        self._damp = p.tau_max / p.speed
        self._tau_lo = -p.tau_max
        f = list(zip(self._db.tolist(), p.kp.tolist(), p.tau_max.tolist(), self._damp.tolist(),
                     self._tau_lo.tolist()))
        self._f = [f[i] for i in self.dyn]
        self._kf = [(f[i][0], f[i][1], float(p.speed[i])) for i in self.kin]
        self.kin_q = [float(self.target[i]) for i in self.kin]      # rad, the kinematic servos' angles
        self.kin_qd = [0.0] * len(self.kin)                          # rad/s
        self._set_target_lists()
        self.latches = 0       # pulses actually taken by the servos (for tests and status)

    def _set_target_lists(self) -> None:
        t = self.target.tolist()
        self._target = [t[i] for i in self.dyn]
        self._ktarget = [t[i] for i in self.kin]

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
        self._set_target_lists()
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
        """torque() on plain floats in the same operation order (same numbers), for the tick:
        angles and rates of the servos that are NOT kinematic (self.dyn order), their torques."""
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

    def advance(self, dt: float) -> tuple[list[float], list[float]]:
        """Move the kinematic servos over one tick of dt (s) with no load: omega = speed * drive.
        Returns (angles rad, rates rad/s) at the end of the tick (fresh lists, self.kin order)."""
        if not self.kin:
            return [], []
        if self.mode == LIMP:
            self.kin_qd = [0.0] * len(self.kin)
            return self.kin_q[:], self.kin_qd[:]
        qs, ws = [], []
        for tg, x, (db, kp, speed) in zip(self._ktarget, self.kin_q, self._kf):
            e = tg - x
            m = abs(e) - db
            if m > 0.0:
                d = kp * (m if e > 0.0 else -m)
                w = speed * (1.0 if d > 1.0 else (-1.0 if d < -1.0 else d))
            else:
                w = 0.0
            qs.append(x + w * dt)
            ws.append(w)
        self.kin_q, self.kin_qd = qs, ws
        return qs[:], ws[:]
