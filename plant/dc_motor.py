"""Leg DC motors: H-bridge driver + brushed motor + gearhead, and the motor-shaft encoder.

Torque law at the joint (armature inductance ignored: L/R ~ 0.1 ms << the 1 ms tick):
    V   = duty * V_supply                      (PWM averaged)
    i   = clip((V - Ke N omega) / R, +-i_max)  (driver current limit)
    tau = clip(N eta Kt i, +-tau_max)          (gearhead rating)
Safe modes of the H-bridge:
    brake: windings shorted (V = 0, current limit still active) -> pure back-EMF damping
    coast: bridge open -> no current, no torque.
The gear-reflected rotor inertia N^2 J_rotor is not a torque: plant/world.py adds it to the
child link's inertia about the joint axis (see world.py for why that is the stable choice).
"""
from __future__ import annotations

import math

import numpy as np

from plant.params import DcParams

RUN, BRAKE, COAST = 0, 1, 2


class DcMotorBank:
    """The 12 leg motor drivers; duty and mode hold until changed, as in a motor driver."""

    def __init__(self, p: DcParams) -> None:
        self.p = p
        n = len(p.kt)
        self._n = n
        self._duty = [0.0] * n          # plain floats: the per-tick path reads them
        self._volt = [0.0] * n
        self._vs = p.v_supply.tolist()
        self.mode = RUN
        self._cur: list[float] | np.ndarray = [0.0] * n
        # precomputed per-joint constants
        self._tq_per_a = p.n * p.eta * p.kt          # N m per A at the joint
        self._emf = p.ke * p.n                       # V per joint rad/s
        self._i_lo, self._tau_lo = -p.i_max, -p.tau_max
        # the same per joint as plain floats, for torque_list (the per-tick path)
        self._f = list(zip(self._emf.tolist(), p.r.tolist(), self._i_lo.tolist(),
                           p.i_max.tolist(), self._tq_per_a.tolist(), self._tau_lo.tolist(), p.tau_max.tolist()))

    @property
    def duty(self) -> np.ndarray:
        """(n,) the duty held now, clipped to -1..1."""
        return np.array(self._duty)

    @property
    def current(self) -> np.ndarray:
        """(n,) A, winding currents of the last torque computation."""
        return np.array(self._cur, dtype=float)

    def set_duty(self, duty: np.ndarray | list[float], enable: bool = True) -> None:
        """Duty -1..1 per joint (clipped, NaN -> 0); enable=False opens the bridges (coast)."""
        if type(duty) is list and all(type(x) is float for x in duty):
            d = duty                            # the plant node's per-tick path: decoded floats
        elif isinstance(duty, np.ndarray) and duty.ndim == 1 and duty.dtype.kind == "f":
            d = duty.tolist()                   # one conversion, then floats
        else:
            d = np.asarray(duty, dtype=float)
            if d.ndim != 1:
                raise ValueError(f"duty must have shape ({self._n},), got {d.shape}")
            d = d.tolist()
        if len(d) != self._n:
            raise ValueError(f"duty must have shape ({self._n},), got ({len(d)},)")
        self._duty = d = [0.0 if x != x else (1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)) for x in d]
        self._volt = [x * vs for x, vs in zip(d, self._vs)]     # V = duty * V_supply, held with the duty
        self.mode = RUN if enable else COAST

    def set_safe(self, mode: str) -> None:
        """'brake' (windings shorted) or 'coast' (bridge open); cleared by set_duty."""
        if mode == "brake":
            self.mode = BRAKE
        elif mode == "coast":
            self.mode = COAST
        else:
            raise ValueError(f"DC safe mode must be 'brake' or 'coast', got {mode!r}")

    def torque(self, omega: np.ndarray) -> np.ndarray:
        """Joint torques (N m) for joint velocities omega (rad/s) in the current mode."""
        p = self.p
        if self.mode == COAST:
            self._cur = np.zeros_like(omega)
            return self._cur.copy()
        v = self.duty * p.v_supply if self.mode == RUN else 0.0
        i = np.minimum(np.maximum((v - self._emf * omega) / p.r, self._i_lo), p.i_max)   # np.clip is slower
        self._cur = i
        return np.minimum(np.maximum(self._tq_per_a * i, self._tau_lo), p.tau_max)

    def torque_list(self, omega: list[float]) -> list[float]:
        """torque() on plain floats, element by element in the same operation order (same
        numbers): at 12 joints numpy's per-call overhead was most of the cost."""
        if self.mode == COAST:
            self._cur = [0.0] * len(omega)
            return [0.0] * len(omega)
        volt = self._volt if self.mode == RUN else [0.0] * len(omega)     # BRAKE: windings shorted
        cur, out = [], []
        for v, w, (emf, r, ilo, ihi, tqa, tlo, thi) in zip(volt, omega, self._f):
            i = (v - emf * w) / r
            i = ilo if i < ilo else (ihi if i > ihi else i)   # np.minimum(np.maximum(x, lo), hi), NaN kept
            t = tqa * i
            cur.append(i)
            out.append(thi if t > thi else (tlo if t < tlo else t))
        self._cur = cur
        return out


class Encoder:
    """Incremental motor encoder read as a joint angle, quantised to the nearest count."""

    def __init__(self, counts_per_rev: np.ndarray) -> None:
        self.rad_per_count = 2 * np.pi / np.asarray(counts_per_rev, dtype=float)
        self._step = self.rad_per_count.tolist()

    def read(self, q: np.ndarray) -> np.ndarray:
        """Joint angle (rad) as the encoder counter reports it (homed at q = 0)."""
        return np.floor(q / self.rad_per_count + 0.5) * self.rad_per_count

    def read_list(self, q: list[float]) -> list[float]:
        """read() on plain floats, the same operations (same numbers)."""
        floor = math.floor
        return [floor(x / s + 0.5) * s for x, s in zip(q, self._step)]
