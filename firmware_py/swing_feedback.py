"""Swing-sole pose feedback: land the swing foot flat and on time, from the encoders alone.

Why: the joint PIDs track the gait's joint angles to a few mrad, but the swing sole ends the
swing pitched by ~1 deg against the stance sole (its heel ~1 mm low) and ~0.3 mm low, so it
touched down ~45 ms before the plan, still moving forward and down (~50 and ~65 mm/s), and every
landing put a yaw impulse of 600-960 kg cm^2/s^2 (20 ms mean) on the ground that no arm swing
planned by eq. 5 can cancel. The error is in the joint angles (the encoders see it), so the PC104
can correct it: per tick, the swing sole's pose relative to the stance sole is linearised about
the plan (a 6 x 12 Jacobian per plan sample, from the model), its height, roll and pitch error
is integrated (time constant `tau_s`), and the swing leg's joint targets move along the leg's
inverse Jacobian to cancel it. When single support ends the correction fades out within a few
ms (`decay_s`, 5 ms): a landed foot is not pushed into the floor (a 20 / 50 ms fade: yaw peak
873 / 881 instead of 770). x, y and yaw are left to the joint PIDs: regulating
them too fought the gait's forward motion (yaw peak 959 -> 1503-2217).

Measured, in-process yaw scenario (Table 1 gait, 4 steps), plant's 20 ms-mean ground yaw peak
with / without arm swing, seeds 0, 1, 2: 959 / 2581, 1079 / 2833, 898 / 2612 (ratios 0.37, 0.38,
0.34) -> 770 / 2606, 895 / 2868, 817 / 2562 (0.30, 0.31, 0.32); landings -40..-49 ms -> -33..+13 ms
against the plan, at 2-14 instead of 14-58 mm/s forward. Height alone (z): 915 / 2466; tau 30 / 15 /
10 / 8 ms (seed 0): 854 / 780 / 767 / 780. What is left is mid-swing: the legs' and the arms' yaw
moments both reach the ground ~1.3x larger and tens of ms later than eq. 3's rigid point masses
say, and not by the same filter (stiffer hip yaw joints, x2 / x4: no better, 783 / 950).
Re-measured 2026-12-15 (first contact of each sole, seed 0, the plant with its rotor correction):
the soles land 23-32 ms after the plan with this feedback and 23-33 ms before it without. The
height profile leaves a sole 0.24 mm above the floor 25 ms before touch-down, so a fraction of a
millimetre of stance-sole tilt, which the encoders cannot see, moves a landing by tens of ms
either way. Landing through the floor (a target 0.5-1.5 mm low, ramped in over the swing's last
30-60 ms) moved the touch-down peaks (723 -> 368-669 at 3.96 s) but not the ratio (0.293-0.325),
which step 3's single support (762-775) holds up as well. Together with the arm swing calibrated
on the plant (arm_swing.ARM_GAIN) a 0.25 mm landing offset (LAND_BELOW_M) takes both down:
0.23 over the bus.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from firmware_py.gait import PHASE_SWING_L, PHASE_SWING_R, GaitPlan
from firmware_py.model import RobotModel

SAMPLE_EVERY = 5            # plan rows between Jacobian samples (5 ms: the legs move little)
AXES = (2, 3, 4)            # relative-pose components regulated: z, roll, pitch (of x y z rx ry rz)
LIMIT = np.array([4e-3, 4e-3, 4e-3, 0.05, 0.05, 0.05])   # m, rad: bound of the integrated error
LAND_BELOW_M = 2.5e-4       # the swing sole's height target at touch-down, below the plan's (m) ...
LAND_RAMP_S = 0.075         # ... ramped in (raised cosine) over the swing's last this many seconds
# Why: the soles landed 23-32 ms late (docstring), a fraction of a mm above the floor that the
# encoders cannot see; 0.25 mm lower lands them near the plan. Tuned with arm_swing.ARM_GAIN.
_FD_STEP = 1e-4             # rad, finite-difference step of the Jacobians


def _relative_pose(model: RobotModel, leg_q: np.ndarray, swing: int) -> pin.SE3:
    """The swing sole's frame in the stance sole's frame (swing 0 = left, 1 = right)."""
    left, right = model.foot_poses(leg_q)
    return right.actInv(left) if swing == 0 else left.actInv(right)


class SwingPoseFeedback:
    """Per-tick correction of the swing leg's joint targets (rad, 12, DBC order)."""

    def __init__(self, model: RobotModel, plan: GaitPlan, tau_s: float = 0.010,
                 decay_s: float = 0.005, land_below_m: float = LAND_BELOW_M,
                 land_ramp_s: float = LAND_RAMP_S) -> None:
        if tau_s <= 0 or decay_s <= 0 or land_ramp_s <= 0:
            raise ValueError(f"tau_s, decay_s and land_ramp_s must be > 0, "
                             f"got {tau_s}, {decay_s}, {land_ramp_s}")
        self.gain = plan.dt / tau_s
        self.keep = 1.0 - plan.dt / decay_s
        self._q_plan = plan.leg_q
        swing = np.full(len(plan.phase), -1, dtype=np.int8)
        swing[plan.phase == PHASE_SWING_L] = 0
        swing[plan.phase == PHASE_SWING_R] = 1
        # every plan row of a single support points at the nearest Jacobian sample of the same
        # swing (-1: not in single support)
        self._sample_of = np.full(len(plan.phase), -1, dtype=np.int32)
        rows = np.flatnonzero(swing >= 0)
        samples: list[int] = []
        for run in np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1) if rows.size else []:
            first, n = len(samples), (run.size - 1) // SAMPLE_EVERY + 1
            samples.extend(run[::SAMPLE_EVERY].tolist())
            nearest = (run - run[0] + SAMPLE_EVERY // 2) // SAMPLE_EVERY
            self._sample_of[run] = first + np.minimum(nearest, n - 1)
        samples = np.asarray(samples, dtype=np.int64)
        # per plan row: the height target's offset (m, <= 0), ramped in before each touch-down
        self._land_z = np.zeros(len(plan.phase))
        ramp = max(int(round(land_ramp_s / plan.dt)), 1)
        for end in np.flatnonzero((swing[:-1] >= 0) & (swing[1:] != swing[:-1])) + 1:
            a = max(0, end - ramp)
            x = np.arange(a, end) - a
            self._land_z[a:end] = -land_below_m * (0.5 - 0.5 * np.cos(np.pi * x / ramp))
        self._jac = np.zeros((samples.size, len(AXES), 12))     # regulated pose error per dq
        self._inv = np.zeros((samples.size, 12, len(AXES)))     # swing-leg dq per pose change
        for n, i in enumerate(samples):
            self._jac[n], self._inv[n] = self._linearise(model, plan.leg_q[i], int(swing[i]))
        self._side_of_sample = swing[samples].astype(int)
        self._limit = LIMIT[list(AXES)]
        self._last = -1
        self.error = np.zeros(len(AXES))     # integrated pose error (m, rad), stance-sole frame

    @staticmethod
    def _linearise(model: RobotModel, q: np.ndarray, swing: int) -> tuple[np.ndarray, np.ndarray]:
        pose = _relative_pose(model, q, swing)
        jac = np.empty((6, 12))
        for j in range(12):
            dq = q.copy()
            dq[j] += _FD_STEP
            jac[:, j] = pin.log6(pose.actInv(_relative_pose(model, dq, swing))).vector / _FD_STEP
        rot = pose.rotation                      # the twist, swing-sole frame -> stance-sole frame
        jac[:3] = rot @ jac[:3]
        jac[3:] = rot @ jac[3:]
        leg = slice(6 * swing, 6 * swing + 6)
        inv = np.zeros((12, len(AXES)))
        inv[leg] = np.linalg.inv(jac[:, leg])[:, list(AXES)]   # move only the regulated components
        return jac[list(AXES)], inv

    def update(self, i: int, leg_q: np.ndarray) -> np.ndarray | None:
        """Correction for plan row i from the measured leg angles (rad); None when there is none."""
        n = self._sample_of[i]
        if n >= 0:
            if self._last >= 0 and self._side_of_sample[self._last] != self._side_of_sample[n]:
                self.error[:] = 0.0                  # the other foot swings: a new error
            err = self._jac[n] @ (self._q_plan[i] - leg_q)          # plan - measured
            err[0] += self._land_z[i]                                # z: AXES[0]
            self.error = np.clip(self.error + self.gain * err, -self._limit, self._limit)
            self._last = n
        else:
            if not self.error.any():
                return None
            self.error *= self.keep
            if np.abs(self.error).max() < 1e-6:    # 1 um, 1 urad: gone
                self.error[:] = 0.0
                return None
        return self._inv[self._last] @ self.error
