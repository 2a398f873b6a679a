"""The firmware's own model of HSR-V, read as data from the one robot description.

The PC104 needs rigid-body numbers for the gait, the yaw moment, the ZMP compensation and the FSR
ZMP: link masses and COMs, leg and foot kinematics, the upper-body inverted pendulum (section 3.1)
and the arm parameters of eq. 4. It reads hsrv_description/hsrv.urdf with Pinocchio and the
nominal datasheet hsrv_hardware.json (motor, servo, FSR chain, standing pose). It never imports
the plant: the plant may perturb the same files, and that difference is the model error.

Conventions: SI units; joint vectors in DBC order (LEG_JOINTS, UPPER_JOINTS); the base is the
pelvis (origin at the hip-centre midpoint); world z up; sole frames l_foot / r_foot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

import hsrv_description

LEG_JOINTS: tuple[str, ...] = (
    "LHipYaw", "LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll",
    "RHipYaw", "RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll",
)
UPPER_JOINTS: tuple[str, ...] = (
    "WaistPitch", "WaistRoll", "NeckYaw", "NeckPitch",
    "LShoulderPitch", "LShoulderRoll", "LUpperArmYaw", "LElbowPitch", "LWristRoll", "LGripper",
    "RShoulderPitch", "RShoulderRoll", "RUpperArmYaw", "RElbowPitch", "RWristRoll", "RGripper",
)
FSR_PADS: tuple[str, ...] = ("L_FL", "L_FR", "L_RL", "L_RR", "R_FL", "R_FR", "R_RL", "R_RR")
GRAVITY: float = 9.81  # m/s^2, the firmware's value


@dataclass(frozen=True)
class LegGeometry:
    """Lengths for the analytic leg IK (m), measured from the URDF in the zero pose.

    hip_y: lateral offset of each hip centre from the pelvis origin (left +, right -);
    hip_z: height of the hip centre (roll/pitch axes intersection) relative to the pelvis origin;
    thigh, shank: hip centre -> knee -> ankle centre; ankle_height: ankle centre above the sole.
    axis_sign: +1 where the URDF axis is the canonical +z/+x/+y of yaw/roll/pitch, per leg joint.
    """

    hip_y: float
    hip_z: float
    thigh: float
    shank: float
    ankle_height: float
    axis_sign: tuple[float, ...] = (1.0,) * 12


@dataclass(frozen=True)
class PendulumParams:
    """Upper body as an inverted pendulum about one waist joint (paper section 3.1).

    m_u: mass above the joint (kg); l_u: joint -> upper-body COM distance (m); alpha: initial tilt
    of that COM from vertical towards +x (pitch) or +y (roll) (rad); z_o: joint height above the
    soles (m); joint_sign: joint angle = joint_sign * theta, theta being the COM tilt angle towards
    +x / +y (the waist roll axis is +x, so rolling positive moves the COM to -y: sign -1).
    """

    m_u: float
    l_u: float
    alpha: float
    z_o: float
    joint_sign: float = 1.0


@dataclass(frozen=True)
class ArmParams:
    """The arm model of eq. 4: both arms' mass m_a (kg), half shoulder width delta_y (m, lateral
    distance of each arm's COM from the torso centreline), l_arm (m) shoulder-pitch axis -> arm
    COM, and dx_dpitch_sign: sign of d(arm COM x)/d(shoulder pitch) (URDF: positive pitch swings
    the hanging arm backwards, -1)."""

    m_a: float
    delta_y: float
    l_arm: float
    dx_dpitch_sign: float


class RobotModel:
    """Pinocchio model of the URDF with a free-flyer base, plus the datasheet, for the firmware."""

    def __init__(self, urdf: str | Path | None = None, hardware: dict | None = None) -> None:
        urdf = Path(urdf) if urdf is not None else hsrv_description.urdf_path()
        if not urdf.exists():
            raise FileNotFoundError(f"robot description not found: {urdf}")
        self.hardware: dict = hardware if hardware is not None else hsrv_description.load_hardware()
        self.model: pin.Model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        self.data: pin.Data = self.model.createData()
        m = self.model
        self._jid = {name: m.getJointId(name) for name in LEG_JOINTS + UPPER_JOINTS}
        missing = [n for n, j in self._jid.items() if j >= m.njoints]
        if missing:
            raise ValueError(f"URDF lacks joints {missing}")
        self.leg_idx_q = np.array([m.joints[self._jid[n]].idx_q for n in LEG_JOINTS])
        self.upper_idx_q = np.array([m.joints[self._jid[n]].idx_q for n in UPPER_JOINTS])
        self.foot_frame = {s: m.getFrameId(f"{s.lower()}_foot") for s in ("L", "R")}
        self.pad_frame = [m.getFrameId(f"fsr_{p}") for p in FSR_PADS]
        self.total_mass: float = float(sum(i.mass for i in m.inertias))
        # body masses (one per Pinocchio joint body: fixed links merged), index 0 = universe
        self.body_masses = np.array([m.inertias[j].mass for j in range(1, m.njoints)])
        self.body_levers = np.array([m.inertias[j].lever for j in range(1, m.njoints)])
        self._axis = {j: self._joint_axis_local(j) for j in range(2, m.njoints)}
        pose = self.hardware["standing_pose"]
        self.standing_leg_q = np.array([pose["joints"][n] for n in LEG_JOINTS], dtype=float)
        self.standing_upper_q = np.array([pose["joints"][n] for n in UPPER_JOINTS], dtype=float)
        self.standing_base_height: float = float(pose["base_height_m"])
        motors = self.hardware["dc_motors"]
        self.leg_rotor_inertia = np.array([float(motors[n].get("reflected_inertia_kgm2", 0.0))
                                           for n in LEG_JOINTS])    # kg m^2 at the joint
        self._q_legs = self.q_full(self.standing_leg_q, base_xyz=np.zeros(3))
        self._fL, self._fR = self.foot_frame["L"], self.foot_frame["R"]
        self.leg_geometry: LegGeometry = self._measure_leg_geometry()
        self.pad_xy: np.ndarray = self._pad_positions()  # (8, 2) in each sole frame
        fg = self.hardware.get("geometry", {})
        self.foot_length: float = float(fg.get("foot_length_m", 0.1))
        self.foot_width: float = float(fg.get("foot_width_m", 0.06))

    # ---------------------------------------------------------------- configuration vectors
    def q_full(self, leg_q: np.ndarray, upper_q: np.ndarray | None = None,
               base_xyz: np.ndarray | None = None, base_R: np.ndarray | None = None) -> np.ndarray:
        """Pinocchio configuration from DBC-ordered joint vectors and a base pose (world)."""
        q = pin.neutral(self.model)
        if base_xyz is None:
            base_xyz = np.array([0.0, 0.0, self.standing_base_height])
        q[0:3] = base_xyz
        if base_R is not None:
            q[3:7] = pin.Quaternion(np.asarray(base_R, dtype=float)).coeffs()
        q[self.leg_idx_q] = leg_q
        q[self.upper_idx_q] = self.standing_upper_q if upper_q is None else upper_q
        return q

    # ---------------------------------------------------------------- kinematics
    def foot_poses(self, leg_q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        """Sole frames (l_foot, r_foot) in the pelvis frame for the 12 leg angles (rad)."""
        q = self._q_legs  # preallocated: base at the origin, upper body at its standing pose
        q[self.leg_idx_q] = leg_q
        pin.forwardKinematics(self.model, self.data, q)
        return (pin.updateFramePlacement(self.model, self.data, self._fL).copy(),
                pin.updateFramePlacement(self.model, self.data, self._fR).copy())

    def body_coms(self, q: np.ndarray) -> np.ndarray:
        """World COM of every body (n_bodies, 3) for a full configuration; pairs with body_masses."""
        pin.forwardKinematics(self.model, self.data, q)
        out = np.empty((self.model.njoints - 1, 3))
        for j in range(1, self.model.njoints):
            M = self.data.oMi[j]
            out[j - 1] = M.translation + M.rotation @ self.body_levers[j - 1]
        return out

    def body_coms_batch(self, leg_q: np.ndarray, upper_q: np.ndarray, base_xyz: np.ndarray) -> np.ndarray:
        """World COM of every body for N samples at once, (N, n_bodies, 3), pelvis kept level.

        Same numbers as body_coms() sample by sample, but a vectorised forward kinematics over the
        tree (every joint here is a revolute about one axis), ~100x faster for a whole gait.
        """
        m = self.model
        leg_q = np.atleast_2d(leg_q)
        n = leg_q.shape[0]
        q = np.zeros((n, m.nq))
        q[:, self.leg_idx_q] = leg_q
        q[:, self.upper_idx_q] = np.broadcast_to(upper_q, (n, self.upper_idx_q.size))
        R = np.empty((m.njoints, n, 3, 3))
        p = np.empty((m.njoints, n, 3))
        R[1] = np.eye(3)
        p[1] = np.broadcast_to(base_xyz, (n, 3))
        out = np.empty((n, m.njoints - 1, 3))
        out[:, 0] = p[1] + self.body_levers[0]
        for j in range(2, m.njoints):
            par = m.parents[j]
            pl = m.jointPlacements[j]
            Rp = R[par] @ pl.rotation
            p[j] = p[par] + R[par] @ pl.translation
            axis = self._axis[j]
            a = q[:, m.joints[j].idx_q]
            c, s_ = np.cos(a), np.sin(a)
            # Rodrigues for a unit axis: R = I + s K + (1 - c) K^2
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            Rj = np.eye(3) + s_[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)
            R[j] = Rp @ Rj
            out[:, j - 1] = p[j] + R[j] @ self.body_levers[j - 1]
        return out

    def com(self, q: np.ndarray) -> np.ndarray:
        """Whole-body COM (world, m)."""
        return pin.centerOfMass(self.model, self.data, q, False).copy()

    def subtree(self, joint: str, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass, world COM, world joint position) of everything carried by `joint`."""
        j = self._jid[joint]
        coms = self.body_coms(q)  # also runs forward kinematics
        bodies = np.asarray(self.model.subtrees[j]) - 1
        w = self.body_masses[bodies]
        return (float(w.sum()), (w[:, None] * coms[bodies]).sum(axis=0) / w.sum(),
                self.data.oMi[j].translation.copy())

    def joint_axis_world(self, joint: str, q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        jm = self.model.joints[self._jid[joint]]
        axis = {"RX": 0, "RY": 1, "RZ": 2}[jm.shortname()[-2:]]
        return self.data.oMi[self._jid[joint]].rotation[:, axis].copy()

    def static_leg_torques(self, leg_q: np.ndarray, upper_q: np.ndarray | None, base_xyz: np.ndarray,
                           zmp_xy: np.ndarray, share_L: float) -> np.ndarray:
        """Leg joint torques (12,), N m, that hold the posture still with the ground carrying the
        weight at zmp_xy (world), a fraction share_L on the left sole (the rest on the right).

        Quasi-static feedforward for the joint PIDs: generalized gravity minus the contact
        wrenches mapped by the sole Jacobians (pelvis level). Each loaded sole takes its force
        at its centre shifted by the same offset, so that the two together act at the ZMP.
        """
        q = self.q_full(leg_q, upper_q, base_xyz)
        m, d = self.model, self.data
        g = pin.computeGeneralizedGravity(m, d, q)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        W = self.total_mass * GRAVITY
        pL = d.oMf[self._fL].translation
        pR = d.oMf[self._fR].translation
        s = min(1.0, max(0.0, float(share_L)))
        base = s * pL[:2] + (1 - s) * pR[:2]
        off = np.asarray(zmp_xy, float) - base
        tau = g.copy()
        for fid, p, share in ((self._fL, pL, s), (self._fR, pR, 1.0 - s)):
            if share <= 0.0:
                continue
            J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            F = np.array([0.0, 0.0, share * W])
            r = np.array([off[0], off[1], -p[2]])      # from the sole origin to the ground point
            tau -= J.T @ np.concatenate([F, np.cross(r, F)])
        return tau[6 + self.leg_idx_q - 7]

    def v_full(self, leg: np.ndarray, upper: np.ndarray, base_xyz: np.ndarray) -> np.ndarray:
        """Pinocchio velocity (or acceleration) vector from DBC-ordered joint rates and the pelvis'
        linear rate (world = base frame: the pelvis is kept level, no angular rate)."""
        v = np.zeros(self.model.nv)
        v[0:3] = base_xyz
        v[self.leg_idx_q - 1] = leg          # revolute joints: idx_v = idx_q - 1 (quaternion base)
        v[self.upper_idx_q - 1] = upper
        return v

    def dynamic_leg_torques(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, zmp_xy: np.ndarray,
                            share_L: float) -> tuple[np.ndarray, np.ndarray]:
        """Inverse dynamics of a planned motion: leg joint torques (12,), N m, and the ground's
        total wrench (6,: force, moment about the ground point below the ZMP, world axes).

        RNEA gives the generalized forces of (q, v, a); the ground must supply the base rows. Each
        loaded sole takes `share` of one wrench, its force at the sole centre shifted by the
        ZMP's offset (as static_leg_torques), and that wrench is solved from the base rows, so
        the horizontal forces of the body's acceleration are in it too (a quasi-static
        feedforward has only the weight). The motors' reflected rotor inertia (datasheet) adds
        J_r qdd at the leg joints: RNEA knows only the links.
        """
        m, d = self.model, self.data
        tau = pin.rnea(m, d, q, v, a).copy()
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        pL, pR = d.oMf[self._fL].translation, d.oMf[self._fR].translation
        s = min(1.0, max(0.0, float(share_L)))
        off = np.asarray(zmp_xy, float) - (s * pL[:2] + (1 - s) * pR[:2])
        A = np.zeros((6, 6))
        maps = []
        for fid, p, share in ((self._fL, pL, s), (self._fR, pR, 1.0 - s)):
            if share <= 0.0:
                continue
            J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            X = np.eye(6)                                    # (force, moment at the ground point)
            X[3:, :3] = pin.skew(np.array([off[0], off[1], -p[2]]))   # -> wrench at the sole origin
            B = share * J.T @ X
            A += B[:6]
            maps.append(B)
        wrench = np.linalg.solve(A, tau[:6])
        for B in maps:
            tau -= B @ wrench
        lv = self.leg_idx_q - 1
        return tau[lv] + self.leg_rotor_inertia * a[lv], wrench

    # ---------------------------------------------------------------- paper's simplified models
    def upper_body_pendulum(self, axis: str = "pitch", leg_q: np.ndarray | None = None,
                            upper_q: np.ndarray | None = None) -> PendulumParams:
        """m_u, l_u, alpha, z_o of section 3.1 about WaistPitch ("pitch", x) or WaistRoll ("roll", y),
        in the given posture (default the standing pose, feet on the ground)."""
        joint = {"pitch": "WaistPitch", "roll": "WaistRoll"}[axis]
        q = self.q_full(self.standing_leg_q if leg_q is None else leg_q, upper_q)
        m_u, com, p = self.subtree(joint, q)
        r = com - p
        horiz = r[0] if axis == "pitch" else r[1]
        l_u = math.hypot(horiz, r[2])
        alpha = math.atan2(horiz, r[2])
        z_o = float(p[2] - self.sole_height(q))
        # joint_sign: does a positive joint rotation move the COM towards +x (+y)?
        a = self.joint_axis_world(joint, q)
        dcom = np.cross(a, r)
        sign = 1.0 if (dcom[0] if axis == "pitch" else dcom[1]) >= 0 else -1.0
        return PendulumParams(m_u=m_u, l_u=l_u, alpha=alpha, z_o=z_o, joint_sign=sign)

    def sole_height(self, q: np.ndarray) -> float:
        """Mean height of the two sole frames (world) for a full configuration."""
        pin.forwardKinematics(self.model, self.data, q)
        zs = [pin.updateFramePlacement(self.model, self.data, f).translation[2]
              for f in self.foot_frame.values()]
        return float(np.mean(zs))

    def arm_params(self) -> ArmParams:
        """m_a, delta_y (eq. 4) and the shoulder-pitch lever, in the standing pose."""
        q = self.q_full(self.standing_leg_q)
        mL, cL, pL = self.subtree("LShoulderPitch", q)
        mR, cR, pR = self.subtree("RShoulderPitch", q)
        delta_y = 0.5 * abs(cL[1] - cR[1])
        rR = cR - pR
        l_arm = math.hypot(rR[0], rR[2])
        a = self.joint_axis_world("RShoulderPitch", q)
        sign = 1.0 if np.cross(a, rR)[0] >= 0 else -1.0
        return ArmParams(m_a=mL + mR, delta_y=delta_y, l_arm=l_arm, dx_dpitch_sign=sign)

    # ---------------------------------------------------------------- internals
    def _joint_axis_local(self, j: int) -> np.ndarray:
        jm = self.model.joints[j]
        short = jm.shortname()
        if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            return np.eye(3)["XYZ".index(short[-1])]
        if short == "JointModelRevoluteUnaligned":
            return np.asarray(jm.axis, dtype=float)
        raise ValueError(f"joint {self.model.names[j]}: only revolute joints supported, got {short}")

    def _measure_leg_geometry(self) -> LegGeometry:
        q = self.q_full(np.zeros(12), base_xyz=np.zeros(3))
        pin.forwardKinematics(self.model, self.data, q)
        pos = {n: self.data.oMi[self._jid[n]].translation.copy() for n in LEG_JOINTS}
        sole = pin.updateFramePlacement(self.model, self.data, self.foot_frame["L"]).translation
        hip = pos["LHipPitch"]
        roll = pos["LHipRoll"]
        if np.linalg.norm(hip - roll) > 1e-9 or np.linalg.norm(
                pos["LAnklePitch"] - pos["LAnkleRoll"]) > 1e-9:
            raise ValueError("analytic leg IK needs intersecting hip roll/pitch and ankle pitch/roll axes")
        yaw = pos["LHipYaw"]
        if abs(yaw[0] - hip[0]) > 1e-9 or abs(yaw[1] - hip[1]) > 1e-9:
            raise ValueError("analytic leg IK needs the hip yaw axis through the hip centre")
        canonical = ("RZ", "RX", "RY", "RY", "RY", "RX") * 2
        signs = []
        for n, c in zip(LEG_JOINTS, canonical):
            jm = self.model.joints[self._jid[n]]
            axis = self.data.oMi[self._jid[n]].rotation[:, "XYZ".index(c[1])]
            if not jm.shortname().endswith(c):
                raise ValueError(f"{n}: expected a {c} joint, URDF has {jm.shortname()}")
            signs.append(1.0 if axis["XYZ".index(c[1])] > 0 else -1.0)
        return LegGeometry(
            hip_y=float(hip[1]), hip_z=float(hip[2]),
            thigh=float(np.linalg.norm(pos["LKneePitch"] - hip)),
            shank=float(np.linalg.norm(pos["LAnklePitch"] - pos["LKneePitch"])),
            ankle_height=float(pos["LAnklePitch"][2] - sole[2]),
            axis_sign=tuple(signs))

    def _pad_positions(self) -> np.ndarray:
        """FSR pad (x, y) in its sole frame, from the URDF, checked against the datasheet."""
        q = self.q_full(np.zeros(12), base_xyz=np.zeros(3))
        pin.forwardKinematics(self.model, self.data, q)
        out = np.empty((8, 2))
        for i, (p, f) in enumerate(zip(FSR_PADS, self.pad_frame)):
            foot = self.foot_frame[p[0]]
            M = pin.updateFramePlacement(self.model, self.data, foot).inverse() * \
                pin.updateFramePlacement(self.model, self.data, f)
            out[i] = M.translation[:2]
            sheet = self.hardware.get("fsr", {}).get("pads", {}).get(p)
            if sheet is not None and abs(sheet["x_m"] - out[i, 0]) + abs(sheet["y_m"] - out[i, 1]) > 1e-6:
                raise ValueError(f"FSR pad {p}: URDF and hsrv_hardware.json disagree")
        return out


@lru_cache(maxsize=1)
def nominal_model() -> RobotModel:
    """The nominal model, built once per process (building takes a few ms)."""
    return RobotModel()
