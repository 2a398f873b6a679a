"""Arm swing that cancels the planned yaw moment (paper section 2.2, eqs. 4-5).

With the arms as two point masses swinging in pitch, oppositely, the ground yaw moment is
T_z = T_z0 + m_a * ddot(Delta x) * Delta y (eq. 4), so ddot(Delta x) = -T_z0 / (m_a Delta y)
(eq. 5) cancels it. Delta x is the right arm COM's forward displacement (the left arm moves by
-Delta x). Integrated twice it would drift (see arm_displacement), so Delta x is the
least-squares fit to eq. 5's acceleration that stays near zero and is at rest at both ends: the
arms return to their standing pose. Delta x -> shoulder pitch by the arm's pendulum lever.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from firmware_py.model import ArmParams, RobotModel


@dataclass
class ArmSwing:
    """Result: dx (N,) right-arm COM displacement (m), ddx (N,) its acceleration (m/s^2),
    pitch_R / pitch_L (N,) shoulder pitch offsets (rad, URDF sign), `gain` (ARM_GAIN) times eq. 5's
    swing; scale < 1 when the swing eq. 5 asks for more than the arm can reach (REACH) or its servo
    can follow (RATE_FRACTION): then the whole swing is scaled down, which cancels that fraction of
    T_z0 instead of clipping into acceleration spikes."""

    dx: np.ndarray
    ddx: np.ndarray
    pitch_R: np.ndarray
    pitch_L: np.ndarray
    scale: float
    params: ArmParams
    gain: float = 1.0


REACH: float = 0.9
"""Largest arm COM displacement used, as a fraction of the shoulder -> arm COM distance."""

RATE_FRACTION: float = 0.62
"""Fastest shoulder pitch rate of eq. 5's swing before ARM_GAIN, as a fraction of the servo's
no-load speed (after ARM_GAIN the arms reach 0.79 of it in the Table 1 walk). An RC servo's
torque falls along its torque-speed line (0.6 N m at rest, 0 at 6.5 rad/s here), and a swinging
arm needs torque for its own acceleration and weight: at the Table 1 gait's unscaled 5.6 rad/s
(0.86 of no-load) it ran at its speed limit, fell ~0.15 rad behind, then stopped harder than the
plan, and that unplanned deceleration was the largest ground yaw moment left (-1032 of -1228
kg cm^2/s^2, 20 ms mean, in-process, seed 0). Yaw scenario, plant-measured 20 ms-mean peak with
/ without arm swing, seeds 0, 1, 2: 1228 / 2801, 1198 / 2894, 1260 / 2686 (REACH only, 0.86)
-> 1022, 1141, 1023 (rate-limited at about this fraction): ratio 0.44 -> 0.38 on average.
0.75 until 2026-12-15; 0.62 with ARM_GAIN, CORNER_RAD_S and the landing below (see ARM_GAIN)."""

ARM_GAIN: float = 1.33
"""The shoulder pitch of the swing, times this. Calibrated on the plant, as one would on the
robot with a force plate: eq. 4's point-mass arms and eq. 3's rigid legs do not say what reaches
the ground (the legs' measured yaw moment is ~1.2x eq. 3's; the real two-link arm on its servo
gives less than eq. 4's point mass). A random search (2026-12-15, in-process yaw scenario, the
20 ms-mean peak ratio with / without arm swing on plant seeds 0-2, ~180 points) over this gain,
RATE_FRACTION, CORNER_RAD_S, the servo lead (gait.ARM_LEAD_EXTRA_S) and the swing sole's landing
offset (swing_feedback.LAND_BELOW_M) found a region (gain 1.34-1.49, rate 0.55-0.64, corner
2.1-2.4 rad/s, lead 26-32 ms, landing 0.22-0.45 mm low) where seeds 0 / 1 / 2 give 0.21-0.25 /
0.26-0.28 / 0.21-0.24, against 0.293 / 0.313 / 0.320 before. The peak is chaotic in the
parameters (gain 1.382 -> 1.38, rate 0.6213 -> 0.62: 0.231 -> 0.242 at seed 0), so the values
are round ones inside the region. 1.33 and not the region's 1.38: the plan's own ratio (eq. 3
with these arms) must stay <= 1/5, and at 1.38 it is 411 / 2004; at 1.33, 398 / 2004. With these
values: in-process 0.235 / 0.277 / 0.215, over the bus (seed 0) 598 / 2598 = 0.23; the swing
reaches 52 deg and 5.2 rad/s (0.79 of the servo's no-load speed). Neither part alone does it:
the arm parameters alone (150 more points) reach 0.277 at best at seed 0 (721 / 2606: the
touch-down at 3.96 s is their floor), the landing alone 0.29-0.33; the landing takes the
touch-down impulses down, the faster arms the single-support residual."""

CORNER_RAD_S: float = 2.2
"""arm_displacement's drift corner for the swing (rad/s; 1.0 until 2026-12-15, see ARM_GAIN)."""


def arm_displacement(tz0: np.ndarray, dt: float, m_a: float, delta_y: float,
                     corner_rad_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 5 integrated without drift: (dx, ddx) with dx = dx' = 0 at both ends.

    Integrating ddx = -T_z0 / (m_a dy) twice drifts (the swing velocity has a non-zero mean over
    a gait cycle). Instead dx is the least-squares fit  min |D2 dx - ddx|^2 + w^4 |dx|^2  with
    the end conditions, D2 the second difference: the acceleration of eq. 5 is followed at the
    gait's frequencies (the fit passes w^4 / (w^4 + corner^4) of it: 99.6 % at a 1.6 s cycle for
    the default 1 rad/s corner) and the slow drift, which would take the arms away, is not.
    ddx is the acceleration of the returned dx (what the arms really do).
    """
    if m_a <= 0 or delta_y <= 0:
        raise ValueError("arm mass and half shoulder width must be > 0")
    target = -np.asarray(tz0, dtype=float) / (m_a * delta_y)
    n = target.size
    if n < 5:
        return np.zeros(n), np.zeros(n)
    lam = corner_rad_s ** 4
    c = 1.0 / dt ** 2
    # D: second difference, rows k = 1 .. n-2; columns = unknowns x_2 .. x_{n-3}
    # (x_0 = x_1 = x_{n-2} = x_{n-1} = 0: at rest at both ends)
    D = sparse.diags([np.full(n - 2, c), np.full(n - 2, -2.0 * c), np.full(n - 2, c)], [0, 1, 2],
                     shape=(n - 2, n)).tocsc()[:, 2:n - 2]
    A = (D.T @ D + lam * sparse.identity(n - 4)).tocsc()
    x = np.zeros(n)
    x[2:n - 2] = spsolve(A, D.T @ target[1:n - 1])
    ddx = np.zeros(n)
    ddx[1:-1] = (x[:-2] - 2 * x[1:-1] + x[2:]) * c
    return x, ddx


def arm_swing_for(model: RobotModel, tz0: np.ndarray, dt: float, corner_rad_s: float = CORNER_RAD_S,
                  gain: float = ARM_GAIN) -> ArmSwing:
    """Shoulder pitch trajectories from the model's arm parameters for a planned T_z0 (N m),
    scaled to stay within REACH and RATE_FRACTION of the shoulder servos' speed (datasheet),
    then times `gain` (ARM_GAIN)."""
    arm = model.arm_params()
    dx, _ = arm_displacement(tz0, dt, arm.m_a, arm.delta_y, corner_rad_s)
    peak_ratio = float(np.max(np.abs(dx))) / arm.l_arm if dx.size else 0.0
    scale = min(1.0, REACH / peak_ratio) if peak_ratio > 0 else 1.0
    servos = model.hardware["rc_servos"]
    max_rate = RATE_FRACTION * min(float(servos[n]["speed_rad_s"]) for n in ("LShoulderPitch", "RShoulderPitch"))
    for _ in range(3):       # the pitch rate is not linear in the scale (arcsin): a few rounds
        pitch = np.arcsin(np.clip(dx * scale / arm.l_arm, -1.0, 1.0))
        rate = float(np.max(np.abs(np.gradient(pitch, dt)))) if dx.size > 1 else 0.0
        if rate <= max_rate * (1 + 1e-9):
            break
        scale *= max_rate / rate
    pitch_R = gain * arm.dx_dpitch_sign * np.arcsin(np.clip(dx * scale / arm.l_arm, -1.0, 1.0))
    dx = arm.dx_dpitch_sign * arm.l_arm * np.sin(pitch_R)       # what the gained swing does
    ddx = np.zeros_like(dx)
    ddx[1:-1] = (dx[:-2] - 2 * dx[1:-1] + dx[2:]) / dt ** 2
    return ArmSwing(dx=dx, ddx=ddx, pitch_R=pitch_R, pitch_L=-pitch_R, scale=scale, params=arm, gain=gain)


def peak(x: np.ndarray) -> float:
    """max |x| (convenience for reports)."""
    return float(np.max(np.abs(x))) if np.size(x) else 0.0


__all__ = ["ArmSwing", "arm_displacement", "arm_swing_for", "peak", "REACH", "RATE_FRACTION", "ARM_GAIN",
           "CORNER_RAD_S"]
