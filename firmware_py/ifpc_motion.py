"""IFPC motion generator (seed 001, section 2 and the section 4 experiment at HSR-V scale).

The posture controller wants the desired motion as generalized inertial forces about a fixed
ground point RF plus their integral terms (eqs. 3-5), and the free extremities' trajectories
with velocity and acceleration (eq. 17). This module produces both from a CoM trajectory, a
desired angular momentum about the CoM (zero by default, as in the paper) and hand circles.

Scale of the ifpc-ellipse experiment: HRP-2 is ~1.54 m / 58 kg, HSR-V ~0.45 m / 4.5 kg. Lengths
are scaled by the height ratio s = 0.45 / 1.54 = 0.292: CoM ellipse x 25 mm -> 7.3 mm, z 50 mm
-> 14.6 mm; hand circle radius 50 mm -> 14.6 mm. Times are the paper's (CoM period 2 s, hands
1.5 s, arms fixed until 4 s, CoM stopped at 12 s, end at 18 s) as the issue fixes them; forces
then scale with the mass (58 -> 4.5 kg) and the accelerations by s.

Frame: world axes, RF at the origin of the feet frame (midpoint of the soles, on the ground).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import math

import numpy as np

GRAVITY = np.array([0.0, 0.0, -9.81])   # m/s^2
HEIGHT_SCALE = 0.45 / 1.54              # HSR-V / HRP-2


@dataclass
class EllipseScenario:
    """Section 4's experiment, lengths scaled by HEIGHT_SCALE (m, s)."""
    com_amp_x: float = 0.025 * HEIGHT_SCALE     # m, sine
    com_amp_z: float = 0.05 * HEIGHT_SCALE      # m, cosine
    com_period: float = 2.0                     # s; also the ramp-up and ramp-down time
    com_stop: float = 12.0                      # s; CoM still (zero velocity/acceleration) after
    hand_radius: float = 0.05 * HEIGHT_SCALE    # m, circle in the x-z plane
    hand_period: float = 1.5                    # s
    hand_start: float = 4.0                     # s; arms fixed in joint space before
    t_end: float = 18.0                         # s

    @classmethod
    def dynamically_similar(cls) -> "EllipseScenario":
        """Times scaled by sqrt(s) too (Froude): the accelerations are then HRP-2's fraction of
        g and the desired ground forces vary ~3.4x more than with the paper's periods, whose
        F_x swings only +-0.36 N and F_z 43.4-44.8 N on HSR-V."""
        k = HEIGHT_SCALE ** 0.5
        base = cls()
        return cls(com_period=base.com_period * k, com_stop=base.com_stop * k,
                   hand_period=base.hand_period * k, hand_start=base.hand_start * k,
                   t_end=base.t_end * k)


@dataclass
class IfpcReference:
    """Everything the posture controller needs at one instant (SI, world axes, about RF)."""
    t: float
    com: np.ndarray        # (3,) r_RF,G
    dcom: np.ndarray
    ddcom: np.ndarray
    L: np.ndarray          # (3,) angular momentum about G, N m s
    dL: np.ndarray
    Q: np.ndarray          # (6,) Q_inertial (eq. 3)
    iQ: np.ndarray         # (6,) eq. 4
    iiQ: np.ndarray        # (6,) eq. 5
    iiiQ: np.ndarray       # (6,) integral of iiQ (the I of the PID, eq. 20)
    stack: np.ndarray      # (18,) iQ, iiQ, iiiQ stacked (what eq. 20 compares)
    grf: np.ndarray        # (6,) desired ground wrench about RF: Q_inertial - Q^g (eq. 2)
    zmp: np.ndarray        # (2,) desired ZMP in the feet frame, m
    hands_active: bool
    # hand references stacked in hand_sides order (3 per side): positions, velocities,
    # accelerations (m, m/s, m/s^2); None while the arms are fixed
    hand_stack: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    hand_sides: tuple[str, ...] = ()

    def _per_side(self, k: int) -> dict[str, np.ndarray]:
        if self.hand_stack is None:
            return {}
        return {s: self.hand_stack[k][3 * i:3 * i + 3] for i, s in enumerate(self.hand_sides)}

    @property
    def hand_pos(self) -> dict[str, np.ndarray]:
        """side -> (3,) desired hand position (empty while the arms are fixed)."""
        return self._per_side(0)

    @property
    def hand_vel(self) -> dict[str, np.ndarray]:
        return self._per_side(1)

    @property
    def hand_acc(self) -> dict[str, np.ndarray]:
        return self._per_side(2)


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)     # shared by every zero-momentum sample: read-only


def _as_array(v) -> np.ndarray:
    return v if isinstance(v, np.ndarray) else np.array(v)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~20x more for one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def smoothstep5(u: float) -> tuple[float, float, float]:
    """Quintic 0->1 ramp on u in [0, 1] with zero 1st and 2nd derivatives at both ends."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2,
            60 * u * (1 - u) * (1 - 2 * u))


def envelope(t: float, ramp: float, stop: float) -> tuple[float, float, float]:
    """Amplitude envelope: grows over [0, ramp], holds, decays over [stop - ramp, stop]."""
    if t < ramp:
        e, de, dde = smoothstep5(t / ramp)
        return e, de / ramp, dde / ramp ** 2
    if t < stop - ramp:
        return 1.0, 0.0, 0.0
    e, de, dde = smoothstep5((stop - t) / ramp)
    return e, -de / ramp, dde / ramp ** 2


def inertial_wrench(mass: float, com: np.ndarray, ddcom: np.ndarray, dL: np.ndarray) -> np.ndarray:
    """Q_inertial about RF (eq. 3): (m a_G, r x m a_G + dL_G)."""
    f = mass * ddcom
    return np.concatenate([f, cross3(com, f) + dL])


def gravity_wrench(mass: float, com: np.ndarray) -> np.ndarray:
    """Q^g about RF (eq. 3): (m g, r x m g)."""
    f = mass * GRAVITY
    return np.concatenate([f, cross3(com, f)])


def zmp_of_wrench(grf: np.ndarray) -> np.ndarray:
    """ZMP (x, y) on the ground plane through RF from the ground wrench about RF (eq. 6)."""
    fz = grf[2]
    if fz <= 1e-9:
        return np.array([np.nan, np.nan])
    return np.array([-grf[4] / fz, grf[3] / fz])


class IfpcMotionGenerator:
    """Desired CoM, angular momentum and hand motion, with the integral terms of eqs. 4-5.

    sample(t) is analytic in t except the time integrals (of r x m vG + L, of m r_G, ...),
    which it integrates by the trapezoid rule from the previous call: call it with nondecreasing t, as a
    1 ms loop does (a call with a smaller t restarts the integrals from 0).
    """

    MAX_STEP = 0.001   # s, trapezoid substep bound for the integrals (error ~1e-10 relative)

    def __init__(self, mass: float, com0: np.ndarray, hand0: dict[str, np.ndarray],
                 scenario: EllipseScenario | None = None,
                 angular_momentum: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None,
                 ) -> None:
        self.mass = float(mass)
        self.com0 = np.asarray(com0, float).copy()
        self._c0 = tuple(self.com0.tolist())     # python floats: numpy scalars cost ~3x per operation
        self.hand0 = {s: np.asarray(p, float).copy() for s, p in hand0.items()}
        self._sides = tuple(self.hand0)
        self._hand0_stack = (np.concatenate([self.hand0[k] for k in self._sides])
                             if self._sides else np.zeros(0))
        self.scenario = scenario or EllipseScenario()
        self.angular_momentum = angular_momentum
        self._restart()

    def _restart(self) -> None:
        self._t = 0.0
        self._f = self._integrand(0.0)   # integrand at self._t
        # [int(r x m v + L) (3), int m r (3), int int(r x m v + L) (3)], python floats (speed)
        self._int = [0.0] * 9

    # -- analytic parts -----------------------------------------------------------------------
    def _planar(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Ellipse offsets (x, z), velocities and accelerations as floats."""
        sc = self.scenario
        w = 2 * math.pi / sc.com_period
        e, de, dde = envelope(t, sc.com_period, sc.com_stop)
        s, c = math.sin(w * t), math.cos(w * t)
        ax, az = sc.com_amp_x, sc.com_amp_z
        # x = Ax e sin(wt), z = Az e cos(wt)
        return (ax * e * s, az * e * c, ax * (de * s + e * w * c), az * (de * c - e * w * s),
                ax * (dde * s + 2 * de * w * c - e * w * w * s),
                az * (dde * c - 2 * de * w * s - e * w * w * c))

    def com_state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """r_RF,G(t) and its first two derivatives (m, m/s, m/s^2)."""
        x, z, dx, dz, ddx, ddz = self._planar(t)
        c0 = self.com0
        return (np.array([c0[0] + x, c0[1], c0[2] + z]), np.array([dx, 0.0, dz]),
                np.array([ddx, 0.0, ddz]))

    def momentum_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired L_G and dL_G/dt (zero unless an angular_momentum callable was given)."""
        if self.angular_momentum is None:
            return np.zeros(3), np.zeros(3)
        L, dL = self.angular_momentum(t)
        return np.asarray(L, float), np.asarray(dL, float)

    def _integrand(self, t: float) -> list[float]:
        """(r x m vG + L_G, m r_G) at t as six floats."""
        x, z, dx, dz, _, _ = self._planar(t)
        m, c0 = self.mass, self._c0
        rx, ry, rz = c0[0] + x, c0[1], c0[2] + z
        lx = ly = lz = 0.0
        if self.angular_momentum is not None:
            lx, ly, lz = (float(v) for v in self.angular_momentum(t)[0])
        return [m * ry * dz + lx, m * (rz * dx - rx * dz) + ly, -m * ry * dx + lz,
                m * rx, m * ry, m * rz]

    def _advance(self, t: float) -> None:
        """Trapezoid rule on y' = (f1(t), m r(t), y1) from self._t to t, substeps <= MAX_STEP."""
        n = max(1, int(math.ceil((t - self._t) / self.MAX_STEP - 1e-9)))
        h = (t - self._t) / n
        y, fa = self._int, self._f
        for i in range(1, n + 1):
            fb = self._integrand(t if i == n else self._t + i * h)
            hh = 0.5 * h
            y1 = [y[0] + hh * (fa[0] + fb[0]), y[1] + hh * (fa[1] + fb[1]), y[2] + hh * (fa[2] + fb[2])]
            y = [y1[0], y1[1], y1[2], y[3] + hh * (fa[3] + fb[3]), y[4] + hh * (fa[4] + fb[4]),
                 y[5] + hh * (fa[5] + fb[5]), y[6] + hh * (y[0] + y1[0]), y[7] + hh * (y[1] + y1[1]),
                 y[8] + hh * (y[2] + y1[2])]
            fa = fb
        self._int, self._f, self._t = y, fa, t

    def hand_state(self, t: float) -> tuple[dict, dict, dict]:
        """Hand circles (paper section 4): x = R sin(wt), z = R cos(wt) about the start position."""
        p6, v6, a6 = self.hand_stack(t)
        sides = self._sides
        return ({k: p6[3 * i:3 * i + 3] for i, k in enumerate(sides)},
                {k: v6[3 * i:3 * i + 3] for i, k in enumerate(sides)},
                {k: a6[3 * i:3 * i + 3] for i, k in enumerate(sides)})

    def hand_stack(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hand circles stacked in hand0's order: positions, velocities, accelerations."""
        sc = self.scenario
        w = 2 * math.pi / sc.hand_period
        s, c = math.sin(w * t), math.cos(w * t)
        rad = sc.hand_radius
        n = len(self._sides)
        off = np.array([rad * s, 0.0, rad * c] * n)
        vel = np.array([rad * w * c, 0.0, -rad * w * s] * n)
        return self._hand0_stack + off, vel, -w * w * off

    # -- the sample ---------------------------------------------------------------------------
    def sample(self, t: float) -> IfpcReference:
        """The desired motion at time t (s since the scenario start).

        Computed on python floats (the sagittal ellipse has few non-zeros; numpy's per-call
        overhead dominated this in the 1 ms loop), then packed into arrays once.
        """
        if t < self._t:
            self._restart()
        if t > self._t:
            self._advance(t)
        m, g = self.mass, -float(GRAVITY[2])
        x, z, dx, dz, ddx, ddz = self._planar(t)
        c0 = self._c0
        rx, ry, rz = c0[0] + x, c0[1], c0[2] + z
        if self.angular_momentum is None:
            L = dL = _ZERO3
        else:
            la, dla = self.angular_momentum(t)
            L, dL = tuple(float(v) for v in la), tuple(float(v) for v in dla)
        fx, fz = m * ddx, m * ddz
        q = [fx, 0.0, fz, ry * fz + dL[0], rz * fx - rx * fz + dL[1], -ry * fx + dL[2]]
        grf = [fx, 0.0, fz + m * g, q[3] + ry * m * g, q[4] - rx * m * g, q[5]]
        zmp = ([-grf[4] / grf[2], grf[3] / grf[2]] if grf[2] > 1e-9 else [math.nan, math.nan])
        f = self._f
        stack = np.array([m * dx, 0.0, m * dz, f[0], f[1], f[2], f[3], f[4], f[5]] + self._int)
        active = t >= self.scenario.hand_start
        hs = self.hand_stack(t) if active else None
        return IfpcReference(t=t, com=np.array([rx, ry, rz]), dcom=np.array([dx, 0.0, dz]),
                             ddcom=np.array([ddx, 0.0, ddz]), L=_as_array(L), dL=_as_array(dL),
                             Q=np.array(q), iQ=stack[:6], iiQ=stack[6:12], iiiQ=stack[12:],
                             stack=stack, grf=np.array(grf), zmp=np.array(zmp),
                             hands_active=active, hand_stack=hs, hand_sides=self._sides)
