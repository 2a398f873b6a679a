"""Offline gait (paper section 2.1): cubic splines through via points from the walking parameters.

As on the robot, the whole walk is computed before it starts and played at 1 ms: pelvis and sole
trajectories in the world frame -> leg IK -> 12 joint angles per ms, plus the planned ZMP (eq. 2
over the model's links), which is what the online compensation (section 3) tracks.

Timing of one step (Ts = supporting time, Table 1: Tr 0.15 + Tw 0.5 + Tp 0.15 = 0.8 s; the
cycle T = 2 Ts is a left and a right step). We read the phases as:
- rising (Tr): the swing foot unloads, still flat on the ground, while the hip sways onto the
  support foot;
- swing (Tw): the foot travels through its via points (lift-off, highest point at mid-swing,
  touch-down), clamped splines so it leaves and lands with zero velocity;
- landing (Tp): the foot, on the ground, takes the load back.
So one step's landing and the next step's rising form a double support of Tp + Tr = 0.3 s in
which the ZMP crosses between the feet (a ZMP cannot jump between feet without one), and the
single support is Tw. The walk starts and ends standing in double support (`settle_s` still,
`shift_s` to sway onto / back from the first and last support foot).

Step size = how far the landing foot ends up ahead of the support foot (Table 1: 8 cm), so a
steady swing travels 2 x step; the first swing travels one step and the last brings the feet
side by side. The lateral hip sway (a via point at each swing's start, middle and end, zero at
each double-support middle) is chosen by a search so that the cart-table ZMP keeps the largest
margin inside the support polygon (the hull of the contacting FSR pads), then the pelvis is
corrected twice so the whole-body COM follows the cart (the swing leg's mass moves it).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.linalg import solve_banded
from scipy.spatial import ConvexHull

from firmware_py.arm_swing import arm_swing_for, ArmSwing
from firmware_py.leg_ik import legs_ik
from firmware_py.model import GRAVITY, UPPER_JOINTS, RobotModel
from firmware_py.multibody import link_com_trajectories, yaw_moment_eq3, zmp_eq2
from firmware_py.servo_map import servo_chain_delay_s

# gait phase codes (Pc104Telemetry.GaitPhase)
PHASE_STAND, PHASE_DOUBLE, PHASE_SWING_L, PHASE_SWING_R, PHASE_DONE = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class GaitParams:
    """Walking parameters; defaults are Table 1 of the paper (times s, lengths m)."""

    cycle_s: float = 1.6           # T, total step time (a left and a right step)
    support_s: float = 0.8         # Ts, supporting time (one step)
    rise_s: float = 0.15           # Tr
    swing_s: float = 0.5           # Tw
    land_s: float = 0.15           # Tp
    step_length_m: float = 0.08    # step size
    foot_height_m: float = 0.025   # maximum foot height (chosen: not in Table 1)
    hip_height_m: float = 0.20     # hip-centre (pelvis origin) height
    n_steps: int = 4
    first_swing: str = "L"
    settle_s: float = 0.5
    shift_s: float = 0.8
    sway_m: float | None = None    # lateral sway amplitude; None = searched for ZMP margin
    foot_y_m: float | None = None  # lateral offset of each sole centre; None = the hip offset
    # (the standing pose's; a narrower stance, e.g. 0.036, needs less sway: 4.1 mm ZMP margin
    # instead of 3.8 and T_z0 2105 instead of 2288, but the plan assumes the feet start there)
    swing_via: int = 9             # via points per swing (3: lift-off, top, touch-down; see swing_via_points)
    dt: float = 0.001              # PC104 period

    def __post_init__(self) -> None:
        if abs(self.cycle_s - 2 * self.support_s) > 1e-9:
            raise ValueError(f"cycle_s must be 2 x support_s (a left and a right step), got {self.cycle_s}, {self.support_s}")
        if self.rise_s + self.swing_s + self.land_s > self.support_s + 1e-9 or min(
                self.rise_s, self.swing_s, self.land_s) <= 0:
            raise ValueError("rise_s, swing_s, land_s must be > 0 and sum to at most support_s")
        if self.first_swing not in ("L", "R") or self.n_steps < 0:
            raise ValueError("first_swing must be 'L' or 'R' and n_steps >= 0")
        if self.swing_via < 3:
            raise ValueError(f"swing_via must be >= 3, got {self.swing_via}")
        if not (0.0 < self.dt <= 0.01):
            raise ValueError("dt must be in (0, 0.01] s")


@dataclass
class GaitPlan:
    """A precomputed motion sampled every dt; index k is tick k of the run.

    leg_q (N, 12) and upper_q (N, 16) joint angles (rad, DBC order): the targets to send (the arm
    rows lead the arms' motion, upper_motion, by the servo chain's delay: see plan_walk; without
    arm motion the two are the same); pelvis (N, 3), foot_L/foot_R
    (N, 3) sole centres, world (m); zmp_world (N, 2) planned ZMP by eq. 2; zmp_feet (N, 2) the
    same in the feet frame of interfaces.md; phase (N,) uint8 codes PHASE_*; yaw_moment_no_swing
    and yaw_moment (N,) eq. 3 without / with the arm swing (N m; zero arrays when not computed);
    tau_ff (N, 12) quasi-static leg torques (N m) for the PID feedforward (gravity + ground load).
    """

    dt: float
    t: np.ndarray
    leg_q: np.ndarray
    upper_q: np.ndarray
    pelvis: np.ndarray
    foot_L: np.ndarray
    foot_R: np.ndarray
    zmp_world: np.ndarray
    zmp_feet: np.ndarray
    phase: np.ndarray
    yaw_moment_no_swing: np.ndarray
    yaw_moment: np.ndarray
    zmp_margin_m: float = float("nan")
    params: GaitParams | None = None
    arm: ArmSwing | None = None
    tau_ff: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    upper_motion: np.ndarray | None = None   # (N, 16) rad: the arms' planned motion (eqs. 2-3); None: upper_q

    def __len__(self) -> int:
        return self.t.size

    def index(self, tick: int) -> int:
        """Sample for a tick: the plan holds its last sample after its end."""
        return min(max(tick, 0), self.t.size - 1)


# ------------------------------------------------------------------ splines
def _spline_hold(t_via: np.ndarray, y_via: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Clamped cubic spline through the via points, held constant outside them."""
    cs = CubicSpline(t_via, y_via, bc_type="clamped")
    return cs(np.clip(t, t_via[0], t_via[-1]))


def swing_via_points(a: float, b: float, n_via: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Via points of one swing over [a, b] s: times, forward fraction (0 -> 1), height fraction.

    n_via = 3 is the plain reading of section 2.1 (lift-off, top of the swing, touch-down, a
    clamped spline through them): zero velocity at both ends but not zero acceleration, so the
    foot's horizontal acceleration, hence the yaw moment T_z0 of eq. 3 and the ZMP, jump at
    lift-off and at touch-down (T_z0 0 -> ~2300 kg cm^2/s^2 in one ms here). No arm on a 20 ms,
    rate-limited RC servo can cancel a step, and the real legs, lagging the plan, hit the ground
    with it. n_via >= 5 inserts via points (the section's "another via points can be inserted
    easily") on smooth lift-off / landing profiles: forward 10 s^3 - 15 s^4 + 6 s^5 and height
    64 s^3 (1 - s)^3, both with zero velocity and acceleration at both ends, so the foot leaves
    and lands softly and T_z0 starts and ends at zero. The clamped spline through those points
    keeps a small residual acceleration at the ends (it falls with n_via).
    """
    if n_via < 3:
        raise ValueError(f"swing_via needs at least 3 via points, got {n_via}")
    s = np.linspace(0.0, 1.0, n_via)
    if n_via == 3:
        return a + (b - a) * s, s, np.array([0.0, 1.0, 0.0])
    return a + (b - a) * s, s ** 3 * (10 - 15 * s + 6 * s ** 2), 64.0 * s ** 3 * (1 - s) ** 3


def _step_table(p: GaitParams, foot_y: float):
    """Per step: (t_start, swing side, x_from, x_to, support side, support x)."""
    x = {"L": 0.0, "R": 0.0}
    t0 = p.settle_s + p.shift_s
    steps = []
    swing = p.first_swing
    for k in range(p.n_steps):
        sup = "R" if swing == "L" else "L"
        last = k == p.n_steps - 1
        x_to = x[sup] if last else x[sup] + p.step_length_m
        steps.append((t0 + k * p.support_s, swing, x[swing], x_to, sup, x[sup]))
        x[swing] = x_to
        swing = sup
    return steps


def _feet_and_phase(p: GaitParams, t: np.ndarray, foot_y: float, steps):
    feet = {s: np.zeros((t.size, 3)) for s in ("L", "R")}
    feet["L"][:, 1] = foot_y
    feet["R"][:, 1] = -foot_y
    phase = np.full(t.size, PHASE_STAND, dtype=np.uint8)
    t_end = p.settle_s + p.shift_s + p.n_steps * p.support_s
    phase[(t >= p.settle_s) & (t < t_end + p.shift_s)] = PHASE_DOUBLE
    phase[t >= t_end + p.shift_s] = PHASE_DONE if p.n_steps else PHASE_STAND
    for (ts, sw, x0, x1, _sup, _xs) in steps:
        a, b = ts + p.rise_s, ts + p.rise_s + p.swing_s
        after = t >= a
        feet[sw][after, 0] = x1
        inside = (t >= a) & (t <= b)
        ti = t[inside]
        tv, sx, sz = swing_via_points(a, b, p.swing_via)
        feet[sw][inside, 0] = _spline_hold(tv, x0 + (x1 - x0) * sx, ti)
        feet[sw][inside, 2] = _spline_hold(tv, p.foot_height_m * sz, ti)
        phase[(t > a) & (t < b)] = PHASE_SWING_L if sw == "L" else PHASE_SWING_R
    return feet, phase


def _com_x(p: GaitParams, t: np.ndarray, steps, c0: float, gamma: float) -> np.ndarray:
    """Forward COM path: the feet midpoint at every double-support middle, and at most gamma
    behind / ahead of the support foot at swing start / end (keeps the ZMP on the foot);
    c0 = the standing COM's offset ahead of the feet midpoint (start and end pose)."""
    if not steps:
        return np.full(t.size, c0)
    t_via = [p.settle_s, steps[0][0]]
    x_via = [c0, 0.0]
    pos = {"L": 0.0, "R": 0.0}
    for ts, sw, _x0, x1, _sup, xs in steps:
        prev = 0.5 * (pos["L"] + pos["R"])
        pos[sw] = x1
        nxt = 0.5 * (pos["L"] + pos["R"])
        a, b = ts + p.rise_s, ts + p.rise_s + p.swing_s
        t_via += [a, b, ts + p.support_s]
        x_via += [max(prev, min(nxt, xs - gamma)), min(nxt, max(prev, xs + gamma)), nxt]
    t_via.append(steps[-1][0] + p.support_s + p.shift_s)
    x_via.append(x_via[-1] + c0)
    return _spline_hold(np.array(t_via), np.array(x_via), t)


def _pelvis_y(p: GaitParams, t: np.ndarray, steps, sway: float, edge: float) -> np.ndarray:
    if not steps:
        return np.zeros(t.size)
    t_via = [p.settle_s]
    y_via = [0.0]
    for k, (ts, sw, _x0, _x1, sup, _xs) in enumerate(steps):
        s = 1.0 if sup == "L" else -1.0
        a, b = ts + p.rise_s, ts + p.rise_s + p.swing_s
        if k > 0:
            t_via.append(ts)
            y_via.append(0.0)
        else:  # first step: be over the support foot already when it starts
            t_via.append(ts)
            y_via.append(s * edge * sway)
        t_via += [a, 0.5 * (a + b), b]
        y_via += [s * edge * sway, s * sway, s * edge * sway]
        if k == len(steps) - 1:  # last step: stay over the support foot until it has landed
            t_via.append(ts + p.support_s)
            y_via.append(s * edge * sway)
    t_via.append(steps[-1][0] + p.support_s + p.shift_s)
    y_via.append(0.0)
    return _spline_hold(np.array(t_via), np.array(y_via), t)


# ------------------------------------------------------------------ support polygon
def _pad_points(model: RobotModel, side: str, foot_pos: np.ndarray) -> np.ndarray:
    rows = model.pad_xy[:4] if side == "L" else model.pad_xy[4:]
    return rows + foot_pos[:2]


def support_runs(model: RobotModel, foot_L: np.ndarray, foot_R: np.ndarray,
                 phase: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """(start, end, hull equations) for each run of samples with the same contacting pads."""
    contact_L = phase != PHASE_SWING_L
    contact_R = phase != PHASE_SWING_R
    key = np.stack([contact_L, contact_R], 1).astype(float)
    sig = np.concatenate([key, np.where(contact_L[:, None], foot_L[:, :2], 0),
                          np.where(contact_R[:, None], foot_R[:, :2], 0)], axis=1)
    change = np.concatenate([[True], np.any(np.abs(np.diff(sig, axis=0)) > 1e-12, axis=1)])
    starts = np.flatnonzero(change)
    ends = np.append(starts[1:], phase.size)
    runs = []
    for s, e in zip(starts, ends):
        pts = []
        if contact_L[s]:
            pts.append(_pad_points(model, "L", foot_L[s]))
        if contact_R[s]:
            pts.append(_pad_points(model, "R", foot_R[s]))
        runs.append((int(s), int(e), ConvexHull(np.concatenate(pts)).equations))
    return runs


def support_margin(model: RobotModel, zmp: np.ndarray, foot_L: np.ndarray, foot_R: np.ndarray,
                   phase: np.ndarray, runs: list | None = None) -> np.ndarray:
    """Signed distance (m, > 0 inside) of each ZMP sample to the hull of the contacting pads."""
    out = np.empty(zmp.shape[0])
    for s, e, eq in (runs if runs is not None else support_runs(model, foot_L, foot_R, phase)):
        # n . x + c <= 0 inside, |n| = 1
        out[s:e] = -np.max(zmp[s:e] @ eq[:, :2].T + eq[:, 2], axis=1)
    return out


# ------------------------------------------------------------------ the planner
def _cart_zmp(com_xy: np.ndarray, z_c: float, dt: float) -> np.ndarray:
    acc = np.gradient(np.gradient(com_xy, dt, axis=0, edge_order=2), dt, axis=0, edge_order=2)
    return com_xy - z_c / GRAVITY * acc


def _cart_inverse(zmp_err: np.ndarray, z_c: float, dt: float) -> np.ndarray:
    """COM shift d (N, 2) with d - (z_c/g) d'' = zmp_err and d = 0 at both ends (tridiagonal)."""
    n = zmp_err.shape[0]
    k = z_c / (GRAVITY * dt * dt)
    ab = np.zeros((3, n))
    ab[0, 1:] = -k
    ab[1, :] = 1.0 + 2.0 * k
    ab[2, :-1] = -k
    ab[1, 0] = ab[1, -1] = 1.0
    ab[0, 1] = 0.0
    ab[2, -2] = 0.0
    rhs = zmp_err.copy()
    rhs[0] = rhs[-1] = 0.0
    return solve_banded((1, 1), ab, rhs)


FEEDFORWARDS: tuple[str, ...] = ("static", "dynamic")
"""The joint PIDs' torque feedforward along a walk (plan_walk(feedforward=...)).

"static" (the default): gravity and the weight at the planned ZMP. "dynamic": the inverse
dynamics of the planned motion. Measured in the yaw scenario (in-process, seed 0, Table 1 gait, 4
steps, plant's 20 ms-mean ground yaw moment, kg cm^2/s^2), fitting the legs' measured moment
(no arm swing) to eq. 3's by a gain and a lag: static 1.23x, 16 ms late; dynamic 1.08x, 4 ms late
(peak 2606 -> 2147, planned 2004): with it the legs do what the plan says. But the arm swing's
moment still comes 12 ms late and with the servos' own shape (their onsets ~30 ms behind), and
it used to meet legs that were late too: with arm swing the peak rises 764 -> 1055 (ratio 0.29 ->
0.49). Arm targets learned on the plant until the shoulders tracked to 1.4 mrad (an upper bound,
not a controller) brought it to 713-800; the legs' measured moment plus the planned arm moment
(ideal arms) peaks at 555-663, at the touch-downs. So "dynamic" is the choice once the arm servo
chain is planned through a model of its own; until then "static" gives the better ratio.
"""


ARM_LEAD_EXTRA_S = 0.0027
"""Lead of the arm targets beyond the servo chain's delay (27 ms in all): tuned on the plant with
arm_swing.ARM_GAIN, which says how."""


def plan_walk(model: RobotModel, params: GaitParams = GaitParams(), arm_swing: bool = True,
              com_iterations: int = 3, servo_lead_s: float | None = None,
              feedforward: str = "static") -> GaitPlan:
    """The walk of `params`: joint trajectories at dt, planned ZMP, yaw moment with/without arms.

    The arm swing must happen when eq. 5 says, but an RC servo arm trails its target by the
    servo chain's delay (servo_map.servo_chain_delay_s: the 20 ms hold, the latch, the servo's
    velocity lag; 24.3 ms here; None = that plus ARM_LEAD_EXTRA_S), so upper_q, the targets,
    lead upper_motion, the motion eqs. 2-3 were computed with, by servo_lead_s. Measured in the yaw scenario (in-process,
    seed 0, plant-measured 20 ms-mean peak with the plant's rotor correction): 1885 -> 1228
    kg cm^2/s^2 with it (the arms' yaw moment came ~60 ms after the plan's, the legs' ~15 ms).
    feedforward: one of FEEDFORWARDS (tau_ff of the plan)."""
    p = params
    foot_y = model.leg_geometry.hip_y if p.foot_y_m is None else p.foot_y_m
    steps = _step_table(p, foot_y)
    duration = 2 * (p.settle_s + p.shift_s) + p.n_steps * p.support_s
    t = np.arange(int(round(duration / p.dt)) + 1) * p.dt
    feet, phase = _feet_and_phase(p, t, foot_y, steps)

    q_stand = model.q_full(model.standing_leg_q)
    com_off = model.com(q_stand) - q_stand[:3]  # COM relative to the pelvis, standing
    z_c = p.hip_height_m + com_off[2]

    runs = support_runs(model, feet["L"], feet["R"], phase)
    # the search runs on a shorter walk when the steps repeat: first, steady and last steps
    # are all in a 4-step walk, and its optimum is the long walk's
    if p.n_steps > 4:
        ps = replace(p, n_steps=4)
        st_s = _step_table(ps, foot_y)
        t_s = t[: int(round((2 * (p.settle_s + p.shift_s) + 4 * p.support_s) / p.dt)) + 1]
        feet_s, phase_s = _feet_and_phase(ps, t_s, foot_y, st_s)
        runs_s = support_runs(model, feet_s["L"], feet_s["R"], phase_s)
    else:
        ps, st_s, t_s, runs_s = p, steps, t, runs

    def cart_margin(sway: float, edge: float, gamma: float) -> float:
        com = np.stack([_com_x(ps, t_s, st_s, com_off[0], gamma),
                        _pelvis_y(ps, t_s, st_s, sway, edge) + com_off[1]], 1)
        zmp = _cart_zmp(com, z_c, p.dt)
        return float(np.min(support_margin(model, zmp, None, None, None, runs_s)))

    gamma = 0.5 * p.step_length_m * p.swing_s / p.support_s  # constant speed
    if p.sway_m is not None:
        sway, edge = p.sway_m, 0.8
    elif steps:
        # coordinate search: lateral sway (amplitude, edge fraction), then the fore-aft gamma,
        # then the sway again
        grid_y = [(a, f) for a in np.linspace(0.005, 0.045, 17) for f in (0.5, 0.65, 0.8, 0.9, 1.0)]
        grid_x = np.linspace(0.2, 1.2, 11) * gamma
        sway, edge = max(grid_y, key=lambda af: cart_margin(af[0], af[1], gamma))
        # the slowest-changing fore-aft path (largest gamma) whose margin is within 0.5 mm of
        # the best: a COM that stops over each foot buys no margin here but costs yaw moment
        mx = [cart_margin(sway, edge, g) for g in grid_x]
        gamma = max(g for g, mgn in zip(grid_x, mx) if mgn >= max(mx) - 5e-4)
        sway, edge = max(grid_y, key=lambda af: cart_margin(af[0], af[1], gamma))
    else:
        sway, edge = 0.0, 0.0
    px = _com_x(p, t, steps, com_off[0], gamma) - com_off[0]
    py = _pelvis_y(p, t, steps, sway, edge)
    pelvis = np.stack([px, py, np.full(t.size, p.hip_height_m)], axis=1)

    upper = np.broadcast_to(model.standing_upper_q, (t.size, len(UPPER_JOINTS)))
    masses = model.body_masses
    zmp_goal = _cart_zmp(pelvis[:, :2] + com_off[:2], z_c, p.dt)
    for it in range(com_iterations + 1):
        leg_q = legs_ik(model.leg_geometry, feet["L"] - pelvis, feet["R"] - pelvis)
        coms = link_com_trajectories(model, leg_q, upper, pelvis)
        if it < com_iterations:
            # the swing leg's mass and accelerations move the whole-body ZMP off the cart's:
            # shift the pelvis by the cart-table correction that cancels that ZMP error
            err = zmp_eq2(masses, coms, p.dt) - zmp_goal
            pelvis = pelvis.copy()
            pelvis[:, :2] -= _cart_inverse(err, z_c, p.dt)
    zmp = zmp_eq2(masses, coms, p.dt)
    margin = support_margin(model, zmp, feet["L"], feet["R"], phase, runs)
    tz0 = yaw_moment_eq3(masses, coms, zmp, p.dt)
    upper_q = np.array(upper)
    tz = tz0.copy()
    arm = None
    if arm_swing and steps:
        arm = arm_swing_for(model, tz0, p.dt)
        upper_q = upper_q.copy()
        upper_q[:, UPPER_JOINTS.index("RShoulderPitch")] += arm.pitch_R
        upper_q[:, UPPER_JOINTS.index("LShoulderPitch")] += arm.pitch_L
        coms_sw = link_com_trajectories(model, leg_q, upper_q, pelvis)
        zmp_sw = zmp_eq2(masses, coms_sw, p.dt)
        tz = yaw_moment_eq3(masses, coms_sw, zmp_sw, p.dt)
        zmp = zmp_sw
        margin = support_margin(model, zmp, feet["L"], feet["R"], phase, runs)
    if feedforward not in FEEDFORWARDS:
        raise ValueError(f"feedforward must be one of {', '.join(FEEDFORWARDS)}, got {feedforward!r}")
    dyn = feedforward == "dynamic"
    tau_ff = plan_feedforward(model, leg_q, upper_q, pelvis, feet["L"], feet["R"], zmp, phase,
                              every=2 if dyn else 10, dynamic=dyn, dt=p.dt)
    if servo_lead_s is None:
        servo_lead_s = servo_chain_delay_s(model.hardware, p.dt) + ARM_LEAD_EXTRA_S
    lead = int(round(servo_lead_s / p.dt))
    upper_cmd = np.concatenate([upper_q[lead:], np.repeat(upper_q[-1:], lead, axis=0)]) if lead > 0 else upper_q
    mid = 0.5 * (feet["L"] + feet["R"])
    step_of = np.full(t.size, -1, dtype=np.int64)
    for k, st in enumerate(steps):
        step_of[t >= st[0] - 1e-12] = k
    return GaitPlan(dt=p.dt, t=t, leg_q=leg_q, upper_q=upper_cmd, upper_motion=upper_q, pelvis=pelvis, foot_L=feet["L"],
                    foot_R=feet["R"], zmp_world=zmp, zmp_feet=zmp - mid[:, :2], phase=phase,
                    yaw_moment_no_swing=tz0, yaw_moment=tz, zmp_margin_m=float(np.min(margin)),
                    params=p, arm=arm, tau_ff=tau_ff, info={"sway_m": sway, "sway_edge_fraction": edge, "com_x_gamma_m": gamma,
                                             "step_of": step_of, "steps": p.n_steps,
                                             "com_height_m": z_c})


def load_share_left(foot_L: np.ndarray, foot_R: np.ndarray, zmp: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Fraction of the weight on the left sole (N,): 1 / 0 in single support, else the ZMP's
    position along the segment between the sole centres."""
    d = foot_L[:, :2] - foot_R[:, :2]
    s = np.einsum("ij,ij->i", zmp - foot_R[:, :2], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    s = np.clip(s, 0.0, 1.0)
    s[phase == PHASE_SWING_L] = 0.0
    s[phase == PHASE_SWING_R] = 1.0
    return s


def plan_feedforward(model: RobotModel, leg_q: np.ndarray, upper_q: np.ndarray, pelvis: np.ndarray,
                     foot_L: np.ndarray, foot_R: np.ndarray, zmp: np.ndarray, phase: np.ndarray,
                     every: int = 10, dynamic: bool = False, dt: float = 0.001) -> np.ndarray:
    """Leg torques (N, 12) for the joint PIDs' feedforward along a plan, computed every `every`
    samples and interpolated (the load share jumps at lift-off and touch-down: those samples are
    exact). Quasi-static (model.static_leg_torques): gravity and the ground's load on the soles.
    dynamic: the inverse dynamics of the planned motion (model.dynamic_leg_torques, rates by
    finite differences at dt), with the horizontal ground forces and the links' and rotors'
    inertia; see FEEDFORWARDS for what it does to the yaw scenario."""
    n = leg_q.shape[0]
    share = load_share_left(foot_L, foot_R, zmp, phase)
    keys = set(range(0, n, every)) | {n - 1}
    jumps = np.flatnonzero(np.diff(phase.astype(int)) != 0)
    keys |= set(jumps.tolist()) | set((jumps + 1).tolist())
    idx = np.array(sorted(keys))
    if dynamic:
        upper = np.broadcast_to(upper_q, (n, len(UPPER_JOINTS)))
        d1 = lambda x: np.gradient(x, dt, axis=0, edge_order=2)  # noqa: E731
        lv, uv, pv = d1(leg_q), d1(upper), d1(pelvis)
        la, ua, pa = d1(lv), d1(uv), d1(pv)
        tau_k = np.array([model.dynamic_leg_torques(model.q_full(leg_q[k], upper[k], pelvis[k]),
                                                    model.v_full(lv[k], uv[k], pv[k]),
                                                    model.v_full(la[k], ua[k], pa[k]), zmp[k], share[k])[0]
                          for k in idx])
    else:
        tau_k = np.array([model.static_leg_torques(leg_q[k], upper_q[k], pelvis[k], zmp[k], share[k])
                          for k in idx])
    out = np.empty((n, 12))
    for j in range(12):
        out[:, j] = np.interp(np.arange(n), idx, tau_k[:, j])
    return out


def plan_standing(model: RobotModel, duration_s: float, dt: float = 0.001, com_x_m: float | None = None,
                  zmp_des_xy: tuple[float, float] | None = None, hip_height_m: float | None = None) -> GaitPlan:
    """A standing "gait" (no steps), e.g. for the tilt-board experiment.

    com_x_m: put the whole-body COM (hence the static ZMP) at this x in the feet frame by moving
    the pelvis fore/aft (None: the standing pose's own). zmp_des_xy: the desired ZMP reported for
    the compensation (default: the planned one, the COM projection). Sole centres at x = 0.
    """
    if duration_s <= 0:
        raise ValueError("duration_s must be > 0")
    n = int(round(duration_s / dt)) + 1
    t = np.arange(n) * dt
    foot_y = model.leg_geometry.hip_y
    h = model.standing_base_height if hip_height_m is None else hip_height_m
    fL = np.array([0.0, foot_y, 0.0])
    fR = np.array([0.0, -foot_y, 0.0])
    pel = np.array([0.0, 0.0, h])
    for _ in range(20 if com_x_m is not None else 1):
        q_leg = legs_ik(model.leg_geometry, fL - pel, fR - pel)
        com = model.com(model.q_full(q_leg, None, pel))
        if com_x_m is None or abs(com[0] - com_x_m) < 1e-7:
            break
        pel = pel - np.array([com[0] - com_x_m, 0.0, 0.0])
    q_leg = legs_ik(model.leg_geometry, fL - pel, fR - pel)
    com = model.com(model.q_full(q_leg, None, pel))
    zmp = np.broadcast_to(com[:2], (n, 2)).copy()
    zmp_feet = zmp.copy() if zmp_des_xy is None else np.broadcast_to(np.asarray(zmp_des_xy, float), (n, 2)).copy()
    zero = np.zeros(n)
    tau = model.static_leg_torques(q_leg, None, pel, com[:2], 0.5)
    return GaitPlan(dt=dt, t=t, leg_q=np.broadcast_to(q_leg, (n, 12)).copy(),
                    tau_ff=np.broadcast_to(tau, (n, 12)).copy(),
                    upper_q=np.broadcast_to(model.standing_upper_q, (n, 16)).copy(),
                    pelvis=np.broadcast_to(pel, (n, 3)).copy(), foot_L=np.broadcast_to(fL, (n, 3)).copy(),
                    foot_R=np.broadcast_to(fR, (n, 3)).copy(), zmp_world=zmp, zmp_feet=zmp_feet,
                    phase=np.zeros(n, dtype=np.uint8), yaw_moment_no_swing=zero, yaw_moment=zero.copy(),
                    info={"com_xyz": com})
