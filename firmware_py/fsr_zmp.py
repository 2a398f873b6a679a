"""ZMP from the 8 sole FSRs: ADC counts -> pad forces -> centre of pressure per foot and both.

The firmware knows only the datasheet chain of hsrv_hardware.json["fsr"] (no part spread, no
hysteresis), so it inverts that nominal chain and corrects the pads' gains by a calibration
while standing still: the pad forces must add up to the robot's weight and, when the model's
COM is given, put the centre of pressure under it (the smallest gain change that does both).
The ZMP is expressed in the feet frame of interfaces.md (origin midway between the sole centres,
axes the mean of the feet's), which needs the two feet's poses relative to each other: those
come from the leg forward kinematics of the measured joint angles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_py.model import GRAVITY, RobotModel


@dataclass(frozen=True)
class FsrChain:
    """Nominal pad chain: G = (F/1N)^n / R_1N + 1/R_open, V/Vcc = R_m G / (1 + R_m G),
    film saturation F_eff = f_sat tanh(F / f_sat), ADC full scale 2^bits - 1 at Vcc."""

    r_at_1n_ohm: float = 6000.0
    exponent: float = 0.9
    f_sat_n: float = 60.0
    r_open_ohm: float = 1e7
    divider_ohm: float = 1000.0
    adc_bits: int = 10

    @classmethod
    def from_hardware(cls, hw: dict) -> "FsrChain":
        f = hw["fsr"]
        return cls(r_at_1n_ohm=float(f["r_at_1n_ohm"]), exponent=float(f["exponent"]),
                   f_sat_n=float(f["f_sat_n"]), r_open_ohm=float(f["r_open_ohm"]),
                   divider_ohm=float(f["divider_ohm"]), adc_bits=int(f["adc_bits"]))

    @property
    def adc_max(self) -> int:
        return 2 ** self.adc_bits - 1

    def force_to_counts(self, force_n: np.ndarray) -> np.ndarray:
        """Nominal counts (float, unrounded) for pad forces (N); for tests and planning."""
        fs = self.f_sat_n * np.tanh(np.maximum(np.asarray(force_n, dtype=float), 0.0) / self.f_sat_n)
        g = np.power(fs, self.exponent) / self.r_at_1n_ohm + 1.0 / self.r_open_ohm
        rg = self.divider_ohm * g
        return rg / (1.0 + rg) * self.adc_max

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        """Pad forces (N, >= 0) from ADC counts by the inverted nominal chain."""
        v = np.clip(np.asarray(counts, dtype=float) / self.adc_max, 1e-9, 1.0 - 1e-9)
        g = v / (1.0 - v) / self.divider_ohm - 1.0 / self.r_open_ohm
        fs = np.power(np.maximum(g, 0.0) * self.r_at_1n_ohm, 1.0 / self.exponent)
        return self.f_sat_n * np.arctanh(np.minimum(fs / self.f_sat_n, 0.999999))


@dataclass
class FsrZmp:
    """One estimate. zmp_xy (2,) feet frame, m (nan when no foot is loaded); cop_L / cop_R (2,)
    in each sole frame (nan when that foot carries less than the threshold); forces in N."""

    zmp_xy: np.ndarray
    cop_L: np.ndarray
    cop_R: np.ndarray
    force_L: float
    force_R: float
    pad_forces: np.ndarray
    valid: bool

    @property
    def total_force(self) -> float:
        return self.force_L + self.force_R


def _feet_frame_lists(foot_L, foot_R) -> tuple[list[float], list[float], list[float], list[float]]:
    """Origin and x, y, z axes of the feet frame as plain lists (see feet_frame)."""
    return _feet_frame_rows(foot_L.homogeneous.tolist(), foot_R.homogeneous.tolist())


def _feet_frame_rows(HL: list[list[float]], HR: list[list[float]]
                     ) -> tuple[list[float], list[float], list[float], list[float]]:
    """_feet_frame_lists from the two soles' 4x4 homogeneous matrices as nested lists
    (column j of a rotation = the foot's axis j)."""
    o = [0.5 * (HL[0][3] + HR[0][3]), 0.5 * (HL[1][3] + HR[1][3]), 0.5 * (HL[2][3] + HR[2][3])]
    z = [HL[0][2] + HR[0][2], HL[1][2] + HR[1][2], HL[2][2] + HR[2][2]]
    nz = math.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
    z = [z[0] / nz, z[1] / nz, z[2] / nz]
    x = [HL[0][0] + HR[0][0], HL[1][0] + HR[1][0], HL[2][0] + HR[2][0]]
    xz = x[0] * z[0] + x[1] * z[1] + x[2] * z[2]
    x = [x[0] - xz * z[0], x[1] - xz * z[1], x[2] - xz * z[2]]
    nx = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    x = [x[0] / nx, x[1] / nx, x[2] / nx]
    y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]]
    return o, x, y, z


def feet_frame(foot_L, foot_R) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), rotation (3, 3)) of the feet frame from the two sole poses (pin.SE3, any
    common frame): origin at the midpoint, x/y the mean of the feet's x axes, z their mean normal.
    (Plain floats inside: on 3-vectors they are several times faster than numpy.)"""
    o, x, y, z = _feet_frame_lists(foot_L, foot_R)
    return np.array(o), np.array([x, y, z]).T


class FsrZmpEstimator:
    """Counts + measured leg angles -> FsrZmp; holds the per-pad calibration gains."""

    def __init__(self, model: RobotModel, chain: FsrChain | None = None,
                 min_foot_force_n: float = 2.0, gains: np.ndarray | None = None) -> None:
        self.model = model
        self.chain = chain or FsrChain.from_hardware(model.hardware)
        self.pad_xy = model.pad_xy.copy()                  # (8, 2) in each sole frame
        self.min_foot_force_n = float(min_foot_force_n)
        self.gains = np.ones(8) if gains is None else np.asarray(gains, dtype=float).copy()
        # counts are integers: the inverted chain as a lookup table, as a firmware would keep it
        self._lut = self.chain.counts_to_force(np.arange(self.chain.adc_max + 1))
        self._lut_list = self._lut.tolist()
        self._pad_list = self.pad_xy.tolist()
        self._last_lists = None  # feet frame of the last estimate (origin, x axis, y axis)

    # ------------------------------------------------------------------ calibration
    def calibrate(self, counts: np.ndarray, leg_q: np.ndarray | None = None,
                  total_force_n: float | None = None, cop_xy: np.ndarray | None = None) -> np.ndarray:
        """Per-pad gains from samples taken standing still, (K, 8) counts; returns the gains.

        total_force_n: what the pads must add up to (default: model mass x g). cop_xy: where the
        centre of pressure must be, feet frame (e.g. the model COM; None: only the sum is used,
        one common scale). The solution is the least change from one common scale that meets
        both (minimum-norm correction). leg_q: the standing joint angles (default the model's).
        """
        f = np.take(self._lut, self._index(np.atleast_2d(counts)), mode="clip").mean(axis=0)
        W = self.model.total_mass * GRAVITY if total_force_n is None else float(total_force_n)
        if f.sum() <= 0:
            raise ValueError("calibration needs the robot standing on its pads (all FSRs read zero)")
        g0 = np.full(8, W / f.sum())
        if cop_xy is None:
            self.gains = g0
            return self.gains.copy()
        P = self._pad_positions_feet(self.model.standing_leg_q if leg_q is None else leg_q)
        A = np.vstack([f, f * P[:, 0], f * P[:, 1]])
        b = np.array([W, W * cop_xy[0], W * cop_xy[1]])
        self.gains = g0 + A.T @ np.linalg.solve(A @ A.T, b - A @ g0)
        return self.gains.copy()

    # ------------------------------------------------------------------ estimate
    def pad_forces(self, counts: np.ndarray) -> np.ndarray:
        """Calibrated pad forces (N) for counts (8,) or (K, 8)."""
        return self.gains * np.take(self._lut, self._index(counts), mode="clip")

    def _index(self, counts) -> np.ndarray:
        """Counts as LUT indices; non-integers rounded, out-of-range values clipped (by take)."""
        c = np.asarray(counts)
        if c.dtype.kind not in "iu":
            c = np.rint(np.nan_to_num(c, nan=0.0)).astype(np.intp)
        return c

    def estimate(self, counts: np.ndarray, leg_q: np.ndarray) -> FsrZmp:
        """ZMP for one sample: counts (8,) in DBC pad order, leg_q (12,) measured angles (rad)."""
        zx, zy, valid, fL, fR, fl, cop_L, cop_R = self.estimate_fast(np.asarray(counts), leg_q)
        nan2 = (math.nan, math.nan)
        return FsrZmp(zmp_xy=np.array((zx, zy)), cop_L=np.array(cop_L or nan2), cop_R=np.array(cop_R or nan2),
                      force_L=fL, force_R=fR, pad_forces=np.array(fl), valid=valid)

    def estimate_fast(self, counts: np.ndarray | list[int], leg_q: np.ndarray) -> tuple[
            float, float, bool, float, float, list[float], tuple[float, float] | None, tuple[float, float] | None]:
        """estimate() on plain python numbers, the 1 ms path: counts (8,) an array or a list of ints.

        Returns (zmp_x, zmp_y, valid, force_L, force_R, pad forces (8 floats), cop_L, cop_R), the
        ZMP nan when not valid, a CoP None when its foot carries less than the threshold. Same
        arithmetic, in the same order, as estimate() (which calls it)."""
        if isinstance(counts, np.ndarray):
            counts = (counts if counts.dtype.kind in "iu" else self._index(counts)).tolist()
        lut = self._lut_list
        top = len(lut) - 1
        fl = [g * lut[(k if k <= top else top) if k >= 0 else 0]          # np.take(mode="clip")
              for g, k in zip(self.gains.tolist(), counts)]
        f0, f1, f2, f3, f4, f5, f6, f7 = fl
        fL = f0 + f1 + f2 + f3
        fR = f4 + f5 + f6 + f7
        (p0x, p0y), (p1x, p1y), (p2x, p2y), (p3x, p3y), (p4x, p4y), (p5x, p5y), (p6x, p6y), (p7x, p7y) = \
            self._pad_list
        thr = self.min_foot_force_n
        L, R = self.model.foot_poses(leg_q)
        HL = L.homogeneous.tolist()
        HR = R.homogeneous.tolist()
        o, ex, ey, _ = _feet_frame_rows(HL, HR)
        self._last_lists = (o, ex, ey)
        # each loaded foot's CoP point, then their force-weighted mean in the feet frame
        px = py = pz = 0.0
        den = 0.0
        cop_L = cop_R = None
        if fL >= thr:
            cx = (f0 * p0x + f1 * p1x + f2 * p2x + f3 * p3x) / fL
            cy = (f0 * p0y + f1 * p1y + f2 * p2y + f3 * p3y) / fL
            cop_L = (cx, cy)
            H = HL
            px += fL * (H[0][3] + H[0][0] * cx + H[0][1] * cy)
            py += fL * (H[1][3] + H[1][0] * cx + H[1][1] * cy)
            pz += fL * (H[2][3] + H[2][0] * cx + H[2][1] * cy)
            den += fL
        if fR >= thr:
            cx = (f4 * p4x + f5 * p5x + f6 * p6x + f7 * p7x) / fR
            cy = (f4 * p4y + f5 * p5y + f6 * p6y + f7 * p7y) / fR
            cop_R = (cx, cy)
            H = HR
            px += fR * (H[0][3] + H[0][0] * cx + H[0][1] * cy)
            py += fR * (H[1][3] + H[1][0] * cx + H[1][1] * cy)
            pz += fR * (H[2][3] + H[2][0] * cx + H[2][1] * cy)
            den += fR
        valid = den > 0
        if valid:
            dx, dy, dz = px / den - o[0], py / den - o[1], pz / den - o[2]
            zx = ex[0] * dx + ex[1] * dy + ex[2] * dz
            zy = ey[0] * dx + ey[1] * dy + ey[2] * dz
        else:
            zx = zy = math.nan
        return zx, zy, valid, fL, fR, fl, cop_L, cop_R

    def pelvis_xy_in_feet_frame(self) -> np.ndarray:
        """The pelvis origin (x, y) in the feet frame of the last estimate() (saves a second leg
        FK when the compensation needs its pivot there)."""
        if self._last_lists is None:
            raise RuntimeError("call estimate() first")
        return np.array(self.pelvis_xy_floats())

    def pelvis_xy_floats(self) -> tuple[float, float]:
        """pelvis_xy_in_feet_frame() as two python floats."""
        if self._last_lists is None:
            raise RuntimeError("call estimate() first")
        o, ex, ey = self._last_lists
        return (-(ex[0] * o[0] + ex[1] * o[1] + ex[2] * o[2]),
                -(ey[0] * o[0] + ey[1] * o[1] + ey[2] * o[2]))

    def _pad_positions_feet(self, leg_q: np.ndarray) -> np.ndarray:
        """(8, 2) pad positions in the feet frame for a leg posture."""
        L, R = self.model.foot_poses(leg_q)
        o, Rf = feet_frame(L, R)
        out = np.empty((8, 2))
        for i in range(8):
            pose = L if i < 4 else R
            pt = pose.translation + pose.rotation @ np.array([*self.pad_xy[i], 0.0])
            out[i] = (Rf.T @ (pt - o))[:2]
        return out
