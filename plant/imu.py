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
        g, f = [0.0] * 3, [0.0] * 3
        for j in range(3):                             # torso axis j = column j of R: R^T x
            r0, r1, r2 = m[j], m[3 + j], m[6 + j]
            gj = r0 * w0 + r1 * w1 + r2 * w2 + gb[j] + gn * n[j]
            fj = r0 * a0 + r1 * a1 + r2 * a2 + ab[j] + an * n[3 + j]
            g[j] = -gr if gj < -gr else (gr if gj > gr else gj)
            f[j] = -ar if fj < -ar else (ar if fj > ar else fj)
        self._g, self._f = g, f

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
