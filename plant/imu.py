"""Torso IMU: 3-axis gyro and accelerometer in the torso frame, with seeded bias and noise.

The accelerometer measures specific force f = R^T (a - g) (g = (0, 0, -9.81) m/s^2 in the world),
so at rest it reads +9.81 on z. The acceleration a of the IMU point comes from differencing its
world velocity over one tick (PyBullet gives velocities, not accelerations). Outputs saturate at
the sensor's range. Bias is constant per build (params.py); noise is white, one draw per tick.
"""
from __future__ import annotations

import numpy as np

from plant.noise import Noise
from plant.params import ImuParams



class Imu:
    """One IMU; call sample() once per tick with the torso's world state."""

    def __init__(self, p: ImuParams, rng: np.random.Generator, dt: float) -> None:
        self.p = p
        self.rng = rng
        self._noise = Noise(rng, 6)
        self._gyro_bias = p.gyro_bias.tolist()
        self._accel_bias = p.accel_bias.tolist()
        self.dt = dt
        self._v_last: tuple[float, float, float] | None = None
        self._g = [0.0, 0.0, 0.0]
        self._f = [0.0, 0.0, 9.81]

    def sample(self, rot_world_from_torso, v_world, w_world) -> None:
        """Update the readings from the IMU point's world velocity (m/s) and torso rate (rad/s).

        rot_world_from_torso: 3x3, or 9 floats row-major; v_world, w_world: 3 floats each.
        Plain Python on 3-vectors: several times cheaper than numpy calls at this size.
        """
        p = self.p
        v0, v1, v2 = float(v_world[0]), float(v_world[1]), float(v_world[2])
        last = self._v_last
        if last is None:
            a0 = a1 = a2 = 0.0
        else:
            dt = self.dt
            a0, a1, a2 = (v0 - last[0]) / dt, (v1 - last[1]) / dt, (v2 - last[2]) / dt
        self._v_last = (v0, v1, v2)
        a2 += 9.81                                     # a - g, g = (0, 0, -9.81)
        if len(rot_world_from_torso) == 9:             # row-major flat, as pybullet.getMatrixFromQuaternion
            m = rot_world_from_torso
        else:
            m = [float(x) for row in rot_world_from_torso for x in row]
        n = self._noise.next_list()
        w0, w1, w2 = float(w_world[0]), float(w_world[1]), float(w_world[2])
        gr, ar = p.gyro_range, p.accel_range
        gb, ab = self._gyro_bias, self._accel_bias
        gn, an = p.gyro_noise, p.accel_noise
        m0, m1, m2, m3, m4, m5, m6, m7, m8 = m
        ngr, nar = -gr, -ar
        # torso axis j = column j of R: R^T x (unrolled: the same operations in the same order)
        g0 = m0 * w0 + m3 * w1 + m6 * w2 + gb[0] + gn * n[0]
        g1 = m1 * w0 + m4 * w1 + m7 * w2 + gb[1] + gn * n[1]
        g2 = m2 * w0 + m5 * w1 + m8 * w2 + gb[2] + gn * n[2]
        f0 = m0 * a0 + m3 * a1 + m6 * a2 + ab[0] + an * n[3]
        f1 = m1 * a0 + m4 * a1 + m7 * a2 + ab[1] + an * n[4]
        f2 = m2 * a0 + m5 * a1 + m8 * a2 + ab[2] + an * n[5]
        self._g = [ngr if g0 < ngr else (gr if g0 > gr else g0), ngr if g1 < ngr else (gr if g1 > gr else g1),
                   ngr if g2 < ngr else (gr if g2 > gr else g2)]
        self._f = [nar if f0 < nar else (ar if f0 > ar else f0), nar if f1 < nar else (ar if f1 > ar else f1),
                   nar if f2 < nar else (ar if f2 > ar else f2)]

    @property
    def gyro(self) -> np.ndarray:
        return np.array(self._g)

    @property
    def accel(self) -> np.ndarray:
        return np.array(self._f)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(gyro rad/s (3,), accel m/s^2 (3,)) in the torso frame."""
        return np.array(self._g), np.array(self._f)

    def read_list(self) -> list[float]:
        """Gyro xyz then accel xyz as one fresh plain list (the plant node's per-tick path)."""
        return [*self._g, *self._f]
