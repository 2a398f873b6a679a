"""Ground truth for judging the firmware: true ZMP, ground yaw moment, base state, falls.

The true ZMP is the centre of pressure of all robot-ground contact forces (PyBullet's contact
points, normal force along the feet-frame z), expressed in the feet frame of
/work/notes/interfaces.md: origin midway between the two sole centres, x/y the mean of the two
feet's x/y axes, z normal to the soles. The yaw moment is the ground reaction moment about the
feet-frame z axis through the ZMP (normal and friction forces of every contact point): the
free moment the arm swing of seed 000 tries to cancel.
Fall: latched once a link other than the feet (sole plate and pads) touches the ground, the
pelvis drops below FALL_HEIGHT, or the pelvis tilts past FALL_TILT.
measure() reuses what World.read() fetched after the last step (contact points, foot link
states): no second contact query per tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

FALL_HEIGHT = 0.10   # m, pelvis origin above the floor (standing: 0.20)
FALL_TILT = 1.0      # rad, pelvis roll or pitch


@dataclass
class GroundTruth:
    """What really happened at one tick (SI units; world frame unless said)."""
    t: float
    zmp_xy: np.ndarray            # (2,) m, feet frame; NaN when nothing touches
    yaw_moment: float             # N m about the feet-frame z axis at the ZMP
    grf: np.ndarray               # (3,) N, total ground reaction on the robot
    base_pos: np.ndarray          # (3,) m, pelvis link frame origin
    base_rpy: np.ndarray          # (3,) rad, pelvis roll, pitch, yaw
    base_vel: np.ndarray          # (3,) m/s, pelvis link frame origin
    fell: bool
    fsr_force_true: np.ndarray    # (8,) N, pad normal forces, DBC pad order
    leg_q: np.ndarray             # (12,) rad, true joint angles
    upper_q: np.ndarray           # (16,) rad
    board_angle: float = 0.0      # rad about world +y (tilt-board), else 0
    base_ang_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, world


def feet_frame(world) -> tuple[np.ndarray, np.ndarray]:
    """(origin, rotation world<-feet) of the feet frame, queried now."""
    pl, rl = world.sole_frame(0)
    pr, rr = world.sole_frame(1)
    z = rl[:, 2] + rr[:, 2]
    z /= np.linalg.norm(z)
    x = rl[:, 0] + rr[:, 0]
    x -= z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return 0.5 * (pl + pr), np.column_stack([x, y, z])


def contacts(world) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(points (n,3) on the ground, forces on the robot (n,3), robot link per point)."""
    pts, forces, links = [], [], []
    for g in world.ground_ids:
        for cp in pb.getContactPoints(world.robot, g, physicsClientId=world.cid):
            n = np.array(cp[7])
            f = cp[9] * n + cp[10] * np.array(cp[11]) + cp[12] * np.array(cp[13])
            pts.append(cp[6])
            forces.append(f)
            links.append(cp[3])
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), []
    return np.array(pts), np.array(forces), links


def contact_links(world) -> list[int]:
    """Robot link of every robot-ground contact point at the last World.read() (no query)."""
    return [cp[3] for cp in world.contacts]


def touched_ground(world, links: list[int]) -> bool:
    """True when a link other than the feet (plate and pads) is in contact."""
    return any(li not in world.foot_links for li in links)


# measure_flat()'s tuple: index of each quantity (the GroundTruthLog field order, t left out)
FLAT_ZMP, FLAT_YAW, FLAT_GRF, FLAT_BASE_POS, FLAT_BASE_RPY, FLAT_BASE_VEL, FLAT_FELL = 0, 2, 3, 6, 9, 12, 15
FLAT_PAD_FORCE, FLAT_LEG_Q, FLAT_UPPER_Q, FLAT_BOARD, FLAT_ANG_VEL, FLAT_LEN = 16, 24, 36, 52, 53, 56


def measure(world, t: float, pad_force: np.ndarray, fell: bool, board_angle: float = 0.0) -> GroundTruth:
    """Compute the ground truth at the last World.read() (its contacts and foot states).

    measure_flat()'s numbers as a GroundTruth of numpy arrays.
    """
    f = measure_flat(world, np.asarray(pad_force, dtype=float).tolist(), fell, board_angle)
    return GroundTruth(t=t, zmp_xy=np.array(f[0:2]), yaw_moment=float(f[2]), grf=np.array(f[3:6]),
                       base_pos=np.array(f[6:9]), base_rpy=np.array(f[9:12]), base_vel=np.array(f[12:15]),
                       fell=f[15], fsr_force_true=np.array(f[16:24], dtype=float),
                       leg_q=np.array(f[24:36]), upper_q=np.array(f[36:52]), board_angle=f[52],
                       base_ang_vel=np.array(f[53:56]))


def measure_flat(world, pad_force: list[float], fell: bool, board_angle: float = 0.0) -> tuple:
    """The ground truth at the last World.read() as one flat tuple of plain floats, FLAT_LEN long:
    zmp_xy (2), yaw_moment, grf (3), base_pos (3), base_rpy (3), base_vel (3), fell (bool),
    pad forces (8), leg_q (12), upper_q (16), board_angle, base_ang_vel (3) (GroundTruth's units).

    The same quantities as contacts() + feet_frame() and the numpy expressions they suggest, in
    plain float arithmetic: with 4-16 contact points and 3-vectors numpy's per-call overhead was
    most of the cost (~300 us a tick here, as much as the physics step), and a lockstep run logs
    the ground truth every tick; the plant node logs this tuple as it is (no arrays per tick).
    tests/test_plant_ground_truth.py checks it against that numpy reference.
    """
    c = world.cid
    robot = world.robot
    cps = world.contacts
    # feet frame (see feet_frame): origin midway, z the mean sole normal, x the mean x axis
    # made orthogonal to z, y = z x x
    mq = pb.getMatrixFromQuaternion
    (pl, a), (pr, b) = world.sole_frames()
    zx, zy, zz = a[2] + b[2], a[5] + b[5], a[8] + b[8]
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    xx, xy, xz = a[0] + b[0], a[3] + b[3], a[6] + b[6]
    d = xx * zx + xy * zy + xz * zz
    xx, xy, xz = xx - zx * d, xy - zy * d, xz - zz * d
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    ox, oy, oz = 0.5 * (pl[0] + pr[0]), 0.5 * (pl[1] + pr[1]), 0.5 * (pl[2] + pr[2])
    gx = gy = gz = 0.0
    sfz = sxf = syf = 0    # int 0, as sum() starts: the same additions in the same order
    feet = world.foot_links
    touched = False        # touched_ground(): a link other than the feet is in contact
    rows = []              # (point x, y in the feet frame, force x, y in the feet frame)
    for cp in cps:
        nv, f1, l1, f2, l2 = cp[7], cp[10], cp[11], cp[12], cp[13]
        fn = cp[9]
        fx = fn * nv[0] + f1 * l1[0] + f2 * l2[0]
        fy = fn * nv[1] + f1 * l1[1] + f2 * l2[1]
        fz = fn * nv[2] + f1 * l1[2] + f2 * l2[2]
        gx += fx
        gy += fy
        gz += fz
        p = cp[6]
        px, py, pz = p[0] - ox, p[1] - oy, p[2] - oz
        qx, qy = px * xx + py * xy + pz * xz, px * yx + py * yy + pz * yz
        ffz = fx * zx + fy * zy + fz * zz
        rows.append((qx, qy, fx * xx + fy * xy + fz * xz, fx * yx + fy * yy + fz * yz))
        sfz += ffz
        sxf += qx * ffz
        syf += qy * ffz
        if cp[3] not in feet:
            touched = True
    zmp_x = zmp_y = math.nan
    yaw = 0.0
    if rows and sfz > 1e-6:
        zmp_x = sxf / sfz
        zmp_y = syf / sfz
        yaw = sum((r[0] - zmp_x) * r[3] - (r[1] - zmp_y) * r[2] for r in rows)
    pos, orn = pb.getBasePositionAndOrientation(robot, physicsClientId=c)
    m = mq(orn, physicsClientId=c)
    bx, by, bz = world.base_com_local.tolist()
    rx, ry, rz = m[0] * bx + m[1] * by + m[2] * bz, m[3] * bx + m[4] * by + m[5] * bz, m[6] * bx + m[7] * by + m[8] * bz
    base_pos = (pos[0] - rx, pos[1] - ry, pos[2] - rz)     # link frame origin = COM - R c
    v, w = pb.getBaseVelocity(robot, physicsClientId=c)
    # velocity of the origin: v + w x (-R c)
    v_origin = (v[0] - (w[1] * rz - w[2] * ry), v[1] - (w[2] * rx - w[0] * rz), v[2] - (w[0] * ry - w[1] * rx))
    rpy = pb.getEulerFromQuaternion(orn, physicsClientId=c)
    fell = (fell or touched or base_pos[2] < FALL_HEIGHT
            or max(abs(rpy[0]), abs(rpy[1])) > FALL_TILT)
    q = world.q_list
    return (zmp_x, zmp_y, float(yaw), gx, gy, gz, *base_pos, *rpy, *v_origin, bool(fell), *pad_force,
            *q, float(board_angle), *w)
