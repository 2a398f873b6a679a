"""Inertial Forces Posture Controller (seed 001, section 3) for the PC104's 1 ms loop.

Pure computation over numpy arrays and the firmware's own Pinocchio model; no bus, no clock.
Per tick (update):
 1. the arms' actual motion is estimated from the Atmega's commanded angles (ifpc_servo);
 2. the model is evaluated at the reference state (integrated leg references, actual arms), the
    base placed by the support foot, which stays where reset() found it (eq. 11, xi_RF = 0);
 3. hands: decoupled task-space PD (eqs. 16-17) with a damped pseudo-inverse and a null-space
    posture term (the 5-DOF arm is redundant for a 3-D position task), the base and waist
    accelerations entering as known terms (the paper's hip motion from sensors, section 3.1);
 4. support leg: inertial-force PID (eqs. 19-20) with D21, vC2 from the Lagrangian model; the
    other leg follows the closed chain of section 3.3 at acceleration level (plus a small
    closure feedback against integration drift), solved together with the support leg so that
    its momentum is part of eq. 19 (theta_dd_O = S theta_dd_S + s0 substituted);
 5. joint angle references by numerical integration of the accelerations (section 4):
    dtheta_k = dtheta_{k-1} + dt theta_dd_k,  theta_k = theta_{k-1} + dt dtheta_k.

Double support throughout (both feet on the ground, as in the ifpc-ellipse experiment).
The real values of eq. 20 come from the reference state by default (feedback="reference": the
joint PIDs close the loop on the encoders, no encoder noise enters the references) or from the
encoders (feedback="measured", finite-difference velocities low-passed). The hand PD runs every
hand_every ticks (4 ms; the paper ran everything at 5 ms), the rest every tick.
Signs: the errors of eq. 20 are desired minus real, so the gains are positive; the gains are
placed as a triple pole (s + w)^3 of the PID, a double pole of the PD.

Angular rows, measured on HSR-V (ifpc-ellipse, model only): with the paper's L_G = 0 the torso
counter-swings +-8 deg (46 % of the mass is in the legs, whose segments' momentum the torso must
cancel) and the legs drift toward the straight-knee singularity (a fault at 8.0 s); angular="torso"
replaces the three angular rows by a PD on the base orientation (the desired L_G becomes the
one that keeps the torso upright) and stays within knee 0.61-1.46 rad, joint accelerations
<= 7 rad/s^2 (26 with EllipseScenario.dynamically_similar()). It is the default; the
desired ZMP then is the model's (zmp_des), the generator's L_G = 0 wrench is grf_des.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from firmware_py.ifpc_model import LEG_JOINTS, SIDES, UPPER_JOINTS, IfpcModel
from firmware_py.ifpc_motion import (GRAVITY, EllipseScenario, IfpcMotionGenerator, cross3,
                                     zmp_of_wrench)
from firmware_py.ifpc_servo import ServoMotionEstimator

# Arms bent forward for the hand circles: hanging straight they are singular for vertical
# motion. Zero = arms hanging down; negative pitch swings the limb forward
# (hsrv_description/README.md). Upper arm slightly back, forearm forward: the hands sit ~5 cm in
# front of the shoulders and the CoM stays within 1 mm of the standing one (7.5 vs 6.6 mm
# ahead of the feet centre), which keeps the ZMP margin.
IFPC_ARM_POSE: dict[str, float] = {
    "LShoulderPitch": 0.3, "LElbowPitch": -1.5, "RShoulderPitch": 0.3, "RElbowPitch": -1.5}


def ifpc_upper_pose(upper_standing: np.ndarray) -> np.ndarray:
    """The 16 upper-body angles (rad) to hold before reset(): standing pose with IFPC_ARM_POSE."""
    out = np.asarray(upper_standing, float).copy()
    for name, val in IFPC_ARM_POSE.items():
        out[UPPER_JOINTS.index(name)] = val
    return out


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x = b by LAPACK gesv (numpy.linalg.solve costs ~3x more on 6x6 in the 1 ms loop)."""
    _, _, x, info = lapack.dgesv(a, b)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular system in the IFPC (LAPACK info {info})")
    return x


def task_space_pd(jac: np.ndarray, known: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                  pos_ref: np.ndarray, vel_ref: np.ndarray, acc_ref: np.ndarray, kp: float,
                  kv: float, damping: float, acc0: np.ndarray) -> np.ndarray:
    """Eqs. 16-17: limb joint accelerations that make the task converge to its reference.

    jac (k, n) maps the limb's joint accelerations to the task; known (k,) is the rest of the
    task acceleration (Jdot v and the motion of the other joints). J^-1 becomes a damped
    pseudo-inverse J^T (J J^T + damping^2 I)^-1 (redundant limb, singularities); acc0 (n,) is a
    posture acceleration projected into the task's null space.
    """
    up = acc_ref + kv * (vel_ref - vel) + kp * (pos_ref - pos)          # eq. 17
    b = up - known - jac @ acc0
    k = jac.shape[0]
    return jac.T @ solve(jac @ jac.T + damping * damping * np.eye(k), b) + acc0


def ifpc_start_pose() -> tuple[np.ndarray, np.ndarray]:
    """(leg_q (12,), upper_q (16,)) rad to stand in before reset(): the description's
    standing pose with IFPC_ARM_POSE (hsrv_description, read as data)."""
    import hsrv_description
    sp = hsrv_description.standing_pose()
    return (np.array([sp[n] for n in LEG_JOINTS]),
            ifpc_upper_pose(np.array([sp[n] for n in UPPER_JOINTS])))


@dataclass
class IfpcParams:
    """Gains and options (SI units)."""
    dt: float = 0.001                 # s, controller period
    support: str = "right"            # the leg of eqs. 19-20; the other follows (section 3.3)
    force_pole_rad_s: float = 10.0    # triple pole of the inertial-force PID (eq. 20)
    hand_pole_rad_s: float = 8.0      # double pole of the hand PD (eq. 17)
    pinv_damping: float = 0.01        # m, damped least squares for the arm Jacobians
    null_kp: float = 4.0              # 1/s^2, arm posture pull in the task null space
    null_kd: float = 4.0              # 1/s
    closure_kp: float = 400.0         # 1/s^2, other-foot closure against integration drift
    closure_kd: float = 40.0          # 1/s
    arm_speed_limit_rad_s: float = 5.0   # reference joint speed cap (servo: ~6.5 rad/s)
    servo_lead_s: float | None = None    # s, arm targets sent ahead; None: the estimate's lag
    servo_bandwidth_rad_s: float = 40.0  # of the servo motion estimate
    servo_speed_rad_s: float = 6.5
    servo_slot_s: float = 0.02
    feedback: str = "reference"       # "reference" | "measured": where eq. 20's real values come from
    velocity_filter_hz: float = 8.0   # measured leg velocity (finite differences) low-pass: with
                                      # 0.49 mrad encoders, 30 Hz let the D term swing the
                                      # desired ZMP by +-20 mm, 8 Hz by +-5 mm
    angular: str = "torso"            # "torso" | "momentum" (the paper's L_G rows; see docstring)
    torso_pole_rad_s: float = 10.0    # double pole of the torso orientation PD ("torso")
    max_joint_acc_rad_s2: float = 500.0  # above this eq. 19 is taken as singular (a fault)
    hand_base: str = "measured"       # "measured" | "reference": where the hands' base is (see _hands)
    hand_every: int = 4               # ticks between hand PD evaluations (the paper ran all at 5 ms);
                                      # the arm references are integrated every tick
    scenario: EllipseScenario = field(default_factory=EllipseScenario)


@dataclass
class IfpcOutput:
    """One tick's references (rad, DBC joint order) and diagnostics (SI, feet frame)."""
    leg_q_ref: np.ndarray       # (12,)
    leg_dq_ref: np.ndarray      # (12,) feed-forward velocity for the joint PIDs
    upper_q_target: np.ndarray  # (16,) for UpperBodyTarget (arms led by the servo lag)
    grf_des: np.ndarray         # (6,) generator's ground wrench about the feet-frame origin (eq. 2)
    grf_model: np.ndarray       # (6,) ground wrench the commanded accelerations produce (model)
    zmp_des: np.ndarray         # (2,) m
    diag: dict[str, Any]


class IfpcController:
    """IFPC over an IfpcModel: reset(leg_q, upper_q) once standing, then update() every tick."""

    def __init__(self, model: IfpcModel, params: IfpcParams | None = None) -> None:
        self.model = model
        self.p = params or IfpcParams()
        p = self.p
        if p.support not in SIDES:
            raise ValueError(f"support must be 'left' or 'right', not {p.support!r}")
        if p.angular not in ("momentum", "torso"):
            raise ValueError(f"angular must be 'momentum' or 'torso', not {p.angular!r}")
        if p.hand_base not in ("reference", "measured"):
            raise ValueError(f"hand_base must be 'measured' or 'reference', not {p.hand_base!r}")
        if p.feedback not in ("reference", "measured"):
            raise ValueError(f"feedback must be 'reference' or 'measured', not {p.feedback!r}")
        w = p.force_pole_rad_s
        self.kfv, self.kfp, self.kfi = 3 * w, 3 * w * w, w ** 3
        wh = p.hand_pole_rad_s
        self.kpp, self.kpv = wh * wh, 2 * wh
        self.lead = (p.servo_lead_s if p.servo_lead_s is not None
                     else 1.5 * p.servo_slot_s + 2.0 / p.servo_bandwidth_rad_s)
        self.other = "left" if p.support == "right" else "right"
        # eq. 20's sum over the three gains as one (6, 18) product: [kfv I | kfp I | kfi I]
        self._g6x18 = np.hstack([self.kfv * np.eye(6), self.kfp * np.eye(6), self.kfi * np.eye(6)])
        mv = model
        self._sS = mv.leg_slice[p.support]
        self._sO = mv.leg_slice[self.other]
        self._legO_v = mv.leg_v[self.other]
        # a = tv @ (theta_dd_S, 1) over the full velocity: base rows (P | p0), support leg rows
        # identity, other leg rows (S | s0), upper body rows (0 | theta_dd_U)
        self._tv = np.zeros((model.model.nv, 7))
        self._tv[mv.leg_v[p.support], :6] = np.eye(6)
        self._upper_v = mv.upper_iv
        self._arm_u = np.concatenate([mv.arm_upper[s] for s in SIDES])      # into the 16 vector
        self._arm_iq = mv.upper_iq[self._arm_u]
        self._arm_iv = mv.upper_iv[self._arm_u]
        self._na = len(self._arm_u)
        self._rest_u = np.array([i for i in range(len(UPPER_JOINTS)) if i not in set(self._arm_u)])
        self._rest_v = mv.upper_iv[self._rest_u]
        self.motion: IfpcMotionGenerator | None = None

    # ---------------------------------------------------------------------------------------
    def reset(self, leg_q: np.ndarray, upper_q: np.ndarray, t0: float = 0.0) -> None:
        """Standing still with both soles on the ground: fix the world (= feet frame) here.

        t0 is the scenario start: update(t) samples the motion at t - t0.
        """
        m = self.model
        leg_q = np.asarray(leg_q, float).copy()
        upper_q = np.asarray(upper_q, float).copy()
        q_id = m.configuration(pin.SE3.Identity(), leg_q, upper_q)
        feet, _, _ = m.frame_poses(q_id)
        f_l, f_r = feet["left"], feet["right"]
        rot = f_l.rotation @ pin.exp3(0.5 * pin.log3(f_l.rotation.T @ f_r.rotation))
        feet_frame = pin.SE3(rot, 0.5 * (f_l.translation + f_r.translation))
        base = feet_frame.inverse()
        self.foot_pose = {s: base * feet[s] for s in SIDES}
        self.base_rot0 = base.rotation.copy()
        r_o = self.foot_pose[self.other].rotation
        self._ro6 = np.block([[r_o, np.zeros((3, 3))], [np.zeros((3, 3)), r_o]])
        self.ref_point = np.zeros(3)
        q0 = m.configuration(base, leg_q, upper_q)
        _, com0, pads = m.frame_poses(q0)
        self.pads_xy = np.array(pads)[:, :2] if pads else None
        hands = m.hand_terms(q0, np.zeros(m.model.nv)).pos
        self.motion = IfpcMotionGenerator(m.mass, com0, hands, self.p.scenario)
        self.t0 = t0
        self.leg_q = leg_q
        self.leg_dq = np.zeros(12)
        self.upper_home = upper_q.copy()
        self.arm_home = upper_q[self._arm_u].copy()
        self.arm_q = self.arm_home.copy()
        self.arm_dq = np.zeros(self._na)
        self.arm_ddq = np.zeros(self._na)
        self._hand_tick = 0
        self.servo = ServoMotionEstimator(upper_q, self.p.dt, self.p.servo_slot_s,
                                          self.p.servo_bandwidth_rad_s, self.p.servo_speed_rad_s)
        self.base_acc = np.zeros(6)
        self._int = [0.0] * 9            # real: int(r x m v + L), int m r, int int(r x m v + L)
        self._prev_f: list[float] | None = None
        self._meas_prev: np.ndarray | None = None
        self._meas_dq = np.zeros(12)

    # ---------------------------------------------------------------------------------------
    def _measured_momentum(self, leg_q: np.ndarray, uq: np.ndarray, udq: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """(com, iQ) from the encoders (velocities by low-passed finite differences)."""
        p, m = self.p, self.model
        if self._meas_prev is None:
            self._meas_prev = leg_q.copy()
        a = 1.0 - np.exp(-2 * np.pi * p.velocity_filter_hz * p.dt)
        self._meas_dq += a * ((leg_q - self._meas_prev) / p.dt - self._meas_dq)
        self._meas_prev = leg_q.copy()
        s = p.support
        base = m.base_for_foot(leg_q, uq, s, self.foot_pose[s])
        q = m.configuration(base, leg_q, uq)
        v = m.velocity(m.constrained_base_twist(q, self._meas_dq, udq, s), self._meas_dq, udq)
        pin.ccrba(m.model, m.data, q, v)
        com, hg = m.data.com[0].copy(), m.data.hg.vector
        r = com - self.ref_point
        return com, np.concatenate([hg[:3], hg[3:] + cross3(r, hg[:3])])

    def _hands(self, ref, st, uq: np.ndarray, uddq: np.ndarray, leg_meas: np.ndarray | None = None) -> None:
        """Eqs. 16-17 for both hands over the arm reference state; sets self.arm_ddq.

        The model pass is at the servos' estimated angles; the hands at the arm references are
        its first-order extrapolation x_ref = x + J_arm (theta_ref - theta_est), exact to
        ~|dtheta|^2 l (10 um for the 10 mrad the servos lag), which spares a second pass.
        With leg_meas (hand_base="measured") the base is where the encoders of the support leg
        put it, not the reference's (section 3.1: the hip pose from sensors): the same
        first-order step through the base motion the support leg makes, x += J_b P (q_meas -
        q_ref)_S, so the arms take up the legs' tracking error (~1 mm at the hands, 18 s run).
        """
        p = self.p
        jh = st.hand_jac
        ja = jh[:, self._arm_iv]                  # block diagonal: left arm | right arm
        pos = (np.concatenate([st.hands["left"], st.hands["right"]])
               + ja @ (self.arm_q - uq[self._arm_u]))
        if leg_meas is not None:
            pos = pos + jh[:, :6] @ (st.p_s @ (leg_meas[self._sS] - self.leg_q[self._sS]))
        v_a = st.v.copy()
        v_a[self._arm_iv] = self.arm_dq
        # the rest of the hand acceleration: base (last tick's) and the other upper joints
        known = (st.hand_drift + jh[:, :6] @ self.base_acc
                 + jh[:, self._rest_v] @ uddq[self._rest_u])
        xr, vr, ar = ref.hand_stack
        acc0 = -p.null_kp * (self.arm_q - self.arm_home) - p.null_kd * self.arm_dq
        self.arm_ddq = task_space_pd(ja, known, pos, jh @ v_a, xr, vr, ar, self.kpp, self.kpv,
                                     p.pinv_damping, acc0)

    # ---------------------------------------------------------------------------------------
    def update(self, t: float, measured: dict[str, Any], dt: float | None = None) -> IfpcOutput:
        """One controller tick at time t (s; the scenario time is t - t0).

        measured: "upper_q_commanded" (16,) rad, the Atmega's latched, rate-limited commands
        (the arms' actual motion is estimated from it), or "upper_q", "upper_dq", "upper_ddq"
        given directly; "leg_q" (12,) rad encoders (the hands' base with hand_base="measured", eq. 20's real values with feedback="measured"); optional
        "fsr_forces" (8,) N in DBC pad order (diagnostics: grf_z_meas, zmp_meas); "imu" is
        accepted and unused (the flat support foot places the base).
        """
        if self.motion is None:
            raise RuntimeError("IfpcController.update() before reset()")
        p = self.p
        h = p.dt if dt is None else dt
        if "upper_ddq" in measured:
            uq = np.asarray(measured["upper_q"], float)
            udq = np.asarray(measured["upper_dq"], float)
            uddq = np.asarray(measured["upper_ddq"], float)
        else:
            uq, udq, uddq = self.servo.update(measured["upper_q_commanded"])
        ref = self.motion.sample(t - self.t0)
        try:
            return self._tick(ref, measured, uq, udq, uddq, h)
        except np.linalg.LinAlgError as exc:     # singular model (e.g. a knee straight)
            return self._fault(ref, uq, h, str(exc))

    def _fault(self, ref, uq: np.ndarray, h: float, reason: str) -> IfpcOutput:
        """No solvable model this tick: bring the references to rest (50 ms), arms held, and
        say so in diag["fault"] for the node to go safe."""
        self.leg_dq = self.leg_dq - h * self.leg_dq / max(0.05, h)
        self.leg_q = self.leg_q + h * self.leg_dq
        self.arm_dq = np.zeros(self._na)
        self.arm_ddq = np.zeros(self._na)
        upper = self.upper_home.copy()
        upper[self._arm_u] = self.arm_q
        nan6 = np.full(6, np.nan)
        return IfpcOutput(leg_q_ref=self.leg_q.copy(), leg_dq_ref=self.leg_dq.copy(),
                          upper_q_target=upper, grf_des=ref.grf, grf_model=nan6,
                          zmp_des=np.full(2, np.nan),
                          diag={"fault": reason, "com_des": ref.com, "upper_q_est": uq,
                                "hands_active": ref.hands_active})

    def _tick(self, ref, measured: dict[str, Any], uq: np.ndarray, udq: np.ndarray,
              uddq: np.ndarray, h: float) -> IfpcOutput:
        """update() after the servo estimate and the motion sample: model, eqs. 16-20, integration."""
        p, m = self.p, self.model

        # model at the reference state, support foot fixed (ref_point is the world origin)
        hand_tick = ref.hands_active and self._hand_tick % p.hand_every == 0
        st = m.evaluate(self.leg_q, self.leg_dq, uq, udq, p.support, self.foot_pose[p.support],
                        with_hands=hand_tick)
        r = st.com
        rm = r.tolist()                         # the model's COM as floats
        if p.feedback == "measured" and "leg_q" in measured:
            com_real, iq_real = self._measured_momentum(np.asarray(measured["leg_q"], float), uq, udq)
            iql, rl = iq_real.tolist(), com_real.tolist()
        else:                                   # eq. 4 at the model state, on floats
            h0, h1, h2, h3, h4, h5 = st.h.tolist()
            iql = [h0, h1, h2, h3 + rm[1] * h2 - rm[2] * h1, h4 + rm[2] * h0 - rm[0] * h2,
                   h5 + rm[0] * h1 - rm[1] * h0]
            com_real, rl = r, rm

        # real integral terms (trapezoid): eq. 5 and the integral of eq. 5, as floats
        mm = m.mass
        f = iql[3:] + [mm * rl[0], mm * rl[1], mm * rl[2]]
        fa = self._prev_f if self._prev_f is not None else f
        y = self._int
        hh = 0.5 * h
        y1 = [y[0] + hh * (f[0] + fa[0]), y[1] + hh * (f[1] + fa[1]), y[2] + hh * (f[2] + fa[2])]
        self._int = y1 + [y[3] + hh * (f[3] + fa[3]), y[4] + hh * (f[4] + fa[4]), y[5] + hh * (f[5] + fa[5]),
                          y[6] + hh * (y[0] + y1[0]), y[7] + hh * (y[1] + y1[1]), y[8] + hh * (y[2] + y1[2])]
        self._prev_f = f
        real = np.array(iql + f[3:] + self._int)                        # iQ, iiQ, iiiQ
        err = ref.stack - real
        uf = ref.Q + self._g6x18 @ err                                  # eq. 20

        # hands (eqs. 16-17) and their reference integration with the speed cap
        if ref.hands_active:
            if hand_tick:
                leg_meas = measured.get("leg_q") if p.hand_base == "measured" else None
                self._hands(ref, st, uq, uddq, None if leg_meas is None else np.asarray(leg_meas, float))
            self._hand_tick += 1
            dq = self.arm_dq + h * self.arm_ddq
            vmax = p.arm_speed_limit_rad_s
            if np.abs(dq).max() > vmax:
                dq = np.minimum(np.maximum(dq, -vmax), vmax)
            self.arm_dq = dq
        else:
            self.arm_ddq = np.zeros(self._na)
            self.arm_dq = np.zeros(self._na)
        self.arm_q = self.arm_q + h * self.arm_dq

        # eq. 19 with the other leg substituted (section 3.3 at acceleration level), solved in
        # the centroidal frame: dh_G = A_G a + dA_G v with a = T (theta_dd_S, 1)
        jo = st.jo
        err6 = pin.log6(self.foot_pose[self.other].actInv(st.pose_o)).vector
        foot_err = self._ro6 @ err6
        tv = self._tv
        tv[:6, :6] = st.p_s
        tv[:6, 6] = st.p0
        rhs_o = jo[:, :6] @ tv[:6]
        rhs_o[:, 6] += st.drift_o + p.closure_kp * foot_err + p.closure_kd * (jo @ st.v)
        other_map = -solve(jo[:, self._legO_v], rhs_o)   # theta_dd_O = S th_S + s0
        tv[self._legO_v] = other_map
        tv[self._upper_v, 6] = uddq
        mr = st.ag @ tv                                        # (6, 7): D21_eff | offset (at G)
        known = mr[:, 6] + st.dag_v
        mmat = mr[:, :6]
        e_rot = pin.log3(self.base_rot0.T @ st.base.rotation)      # torso tilt, base axes
        if p.angular == "torso":
            # base angular acceleration (local axes, rows 3:6 of P theta_dd + p0) from a PD on
            # the orientation error in the base frame
            wt = p.torso_pole_rad_s
            mmat = mmat.copy()
            mmat[3:] = st.p_s[3:6]
            rhs = np.concatenate([uf[:3] - known[:3],
                                  -wt * wt * e_rot - 2 * wt * st.v[3:6] - st.p0[3:6]])
        else:
            rhs = np.concatenate([uf[:3], uf[3:] - cross3(r, uf[:3])]) - known
        acc_s = solve(mmat, rhs)
        peak = float(np.abs(acc_s).max())
        if not peak <= p.max_joint_acc_rad_s2:              # also NaN
            raise np.linalg.LinAlgError(f"support-leg acceleration {peak:.3g} rad/s^2 (near-singular legs)")
        dh = mr[:, :6] @ acc_s + known                         # model dh_G/dt
        acc_o = other_map[:, :6] @ acc_s + other_map[:, 6]
        self.base_acc = st.p_s @ acc_s + st.p0

        leg_acc = np.empty(12)
        leg_acc[self._sS] = acc_s
        leg_acc[self._sO] = acc_o
        self.leg_dq = self.leg_dq + h * leg_acc
        self.leg_q = self.leg_q + h * self.leg_dq

        upper = self.upper_home.copy()
        upper[self._arm_u] = self.arm_q + self.lead * self.arm_dq + 0.5 * self.lead ** 2 * self.arm_ddq

        d0, d1, d2, d3, d4, d5 = dh.tolist()                 # eq. 2 about the feet-frame origin
        g0, g1, g2 = (mm * GRAVITY).tolist()
        lx, ly, lz = d0 - g0, d1 - g1, d2 - g2               # f_lin; moments: dh_ang + r x f_lin
        grf_model = np.array([lx, ly, lz, d3 + rm[1] * lz - rm[2] * ly, d4 + rm[2] * lx - rm[0] * lz,
                              d5 + rm[0] * ly - rm[1] * lx])
        diag: dict[str, Any] = {
            "com_des": ref.com, "com_model": st.com, "com_real": com_real,
            "pid_err": err, "uF": uf,
            "hands_active": ref.hands_active, "hand_des": ref.hand_pos, "hand_est": st.hands,
            "foot_closure_err": foot_err, "torso_rot_err": e_rot, "leg_acc": leg_acc, "upper_q_est": uq,
        }
        fsr = measured.get("fsr_forces")
        if fsr is not None and self.pads_xy is not None and len(self.pads_xy) == len(fsr):
            fsr = np.asarray(fsr, float)
            fz = float(fsr.sum())
            diag["grf_z_meas"] = fz
            diag["zmp_meas"] = (fsr @ self.pads_xy) / fz if fz > 1e-6 else np.full(2, np.nan)
        return IfpcOutput(leg_q_ref=self.leg_q.copy(), leg_dq_ref=self.leg_dq.copy(),
                          upper_q_target=upper, grf_des=ref.grf, grf_model=grf_model,
                          zmp_des=ref.zmp if p.angular == "momentum" else zmp_of_wrench(grf_model),
                          diag=diag)

    def hands_for(self, leg_q: np.ndarray, upper_q: np.ndarray) -> dict[str, np.ndarray]:
        """Hand points (feet frame, m) for given joint angles with the support foot where reset()
        found it: e.g. the plant's true angles, for the hand-error metric against hand_des."""
        m, s = self.model, self.p.support
        leg_q, upper_q = np.asarray(leg_q, float), np.asarray(upper_q, float)
        q = m.configuration(m.base_for_foot(leg_q, upper_q, s, self.foot_pose[s]), leg_q, upper_q)
        return m.hand_terms(q, np.zeros(m.model.nv)).pos
