"""The HuroSot balance controller of seed 000 on the PC104: gait player + online ZMP compensation.

Each 1 ms tick: FSR counts -> ZMP (feet frame); the offline plan gives the leg joint targets, the
arm swing and the pre-designed ZMP; the compensator (eq. 24 by Cardano) turns the ZMP error into
an upper-body angle; 12 joint PIDs turn the targets into PWM duties. The upper-body targets go to
the Atmega every 20 ms (the node sends them).

Phases: ``ramp`` (0 .. ramp_s) moves the joints from where the encoders say they are to the plan's
first posture; ``calibrate`` (ramp_s .. +calib_s) averages the FSRs standing still and scales
their gains so they sum to the model's weight (no centre-of-pressure assumption: the COM may be
off the model's, and that is what compensation is for); then ``run`` plays the plan from its
start, with compensation.

Which joint swings the "upper body" (documented choice, see DESIGN notes in the README):
``pivot="hip"`` (default) leans everything above the hips with both HipPitch joints (DC motors,
1 ms) for x, and rolls the upper body with WaistRoll (RC servo, 20 ms) for y. ``pivot="waist"``
uses WaistPitch/WaistRoll as in the paper's Fig. 2. On this robot the part above the waist joint
is 2.1 kg with its COM 5 cm above the joint: it can move the ZMP only ~2.4 cm per radian, less
than a 5 deg board tilt moves it (~2 cm), and through a 20 ms servo; the part above the hips
(2.5 kg, ~9 cm) doubles that authority and acts every millisecond.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_py.controller import Command, Sensors
from firmware_py.fsr_zmp import FsrZmpEstimator
from firmware_py.gait import GaitParams, GaitPlan, plan_standing, plan_walk
from firmware_py.joint_pid import JointPid, MotorParams, PidGains
from firmware_py.model import LEG_JOINTS, UPPER_JOINTS, PendulumParams, RobotModel, nominal_model
from firmware_py.swing_feedback import SwingPoseFeedback
from firmware_py.zmp_comp import AxisCompensator, CompensatorConfig

HIP_PITCH = [LEG_JOINTS.index("LHipPitch"), LEG_JOINTS.index("RHipPitch")]
WAIST_PITCH = UPPER_JOINTS.index("WaistPitch")
WAIST_ROLL = UPPER_JOINTS.index("WaistRoll")
PHASE_CODES = {"ramp": 0, "calibrate": 1, "run": 2}   # the log's phase_code


@dataclass(frozen=True)
class HuroSotOptions:
    motion: str = "stand"                 # stand | walk
    steps: int = 20
    zmp_x_m: float = -0.015               # stand: pre-designed ZMP x in the feet frame (m)
    compensation: bool = True
    arm_swing: bool = True
    pivot: str = "hip"                    # hip | waist
    stand_s: float = 60.0                 # length of the standing plan (held after its end)
    ramp_s: float = 1.0
    calib_s: float = 0.2
    comp_theta_max_rad: float = 0.6       # x (hip pivot) clamp; roll keeps 0.35 rad
    roll_compensation_walking: bool = False   # y compensation while walking (see below)
    gait: GaitParams | None = None        # walk: the gait (None: Table 1 with `steps` steps)
    pid: PidGains | None = None           # joint PID gains (None: walk_pid_gains / stand_pid_gains)
    velocity_ff: bool = True              # feed the plan's joint speeds forward (see update)
    swing_feedback: bool = True           # walk: swing-sole pose feedback (firmware_py.swing_feedback)
    feedforward: str = "static"           # walk: the PIDs' torque feedforward (gait.FEEDFORWARDS)
    push_hold: bool = True                # hold the compensation through a push (PUSH_RATE_RAD_S)


def stand_pid_gains() -> PidGains:
    """Joint PID gains standing (tilt-board): kd above the default, the robot's sway on its
    ankles (~3 Hz) needs damping, or the compensation loop excites it."""
    return PidGains(kd=1.0)


def walk_pid_gains() -> PidGains:
    """Joint PID gains walking: as standing, without the integral term. In double support the
    two legs and the ground close a kinematic loop, and 12 position loops with integral action
    on a closed chain have no unique equilibrium: each integrator winds up against the other
    leg's tracking error (up to i_limit, 1.5 N m), the legs twist against each other, and when a
    foot unloads the stored torsion lets go as a yaw slip of the feet. In-process, 4 Table 1
    steps: plant-measured yaw moment peak (20 ms mean) 6540 -> 2700 kg cm^2/s^2 with arm swing,
    5300 -> 3250 without. The quasi-static feedforward (plan.tau_ff) carries the gravity load
    the integral would otherwise learn.

    The roll joints (hip and ankle) get twice the stiffness: in single support they carry the
    body's lateral load, and at the default kp the stance hip roll fell 10-15 mrad behind the
    plan (the quasi-static feedforward misses the sway's dynamics), the pelvis rolled ~0.8 deg
    toward the swing side, and the swing sole, ~2 mm low, touched down ~60 ms early while still
    moving forward at ~10 cm/s: a yaw impulse at every landing. In-process yaw scenario, 20 ms-mean
    ground yaw peak with arm swing, seeds 0-2: 1116, 1184, 1012 -> 959, 1079, 898 kg cm^2/s^2
    (x3 gave no more; all twelve joints x2 made it worse, 1466)."""
    kp = np.full(len(LEG_JOINTS), PidGains.kp)
    kp[[i for i, n in enumerate(LEG_JOINTS) if n.endswith("Roll")]] *= 2.0
    return PidGains(kp=kp, kd=1.0, ki=0.0)


def hip_pendulum(model: RobotModel, leg_q: np.ndarray) -> PendulumParams:
    """The part of the robot above the hips as an inverted pendulum about the hip pitch axis.

    m_u: everything but the two legs; l_u, alpha: its COM from the hip axis midpoint; z_o: the
    hip axis above the soles; joint_sign: both HipPitch joints move by joint_sign * theta for a
    forward COM tilt theta (measured on the model: legs fixed, pelvis turning).
    """
    q = model.q_full(leg_q, base_xyz=np.zeros(3))
    M = model.total_mass
    com = model.com(q)
    mL, cL, pL = model.subtree("LHipYaw", q)
    mR, cR, pR = model.subtree("RHipYaw", q)
    m_u = M - mL - mR
    c_u = (M * com - mL * cL - mR * cR) / m_u
    pivot = 0.5 * (model.data.oMi[model._jid["LHipPitch"]].translation
                   + model.data.oMi[model._jid["RHipPitch"]].translation)
    r = c_u - pivot
    L, R = model.foot_poses(leg_q)
    z_o = float(pivot[2] - 0.5 * (L.translation[2] + R.translation[2]))
    # sign: a positive HipPitch turns the thigh about +y relative to the pelvis; with the feet
    # fixed the pelvis turns the other way, which tilts the COM by -axis_sign * delta about +y
    s = model.leg_geometry.axis_sign[HIP_PITCH[0]]
    return PendulumParams(m_u=float(m_u), l_u=float(math.hypot(r[0], r[2])),
                          alpha=float(math.atan2(r[0], r[2])), z_o=z_o, joint_sign=-s)


RESUME_S = 0.05    # s: the bumpless return from SAFE mode (HuroSotController._bumpless)

# Push hold (not in the paper). The compensation is an integrator of the ZMP error behind a 0.6 Hz
# filter, made for slow disturbances (the tilting board). A push on the torso drives the ZMP to
# the toes for a few tenths of a second while the ankles stop the body; the integrator leaned the
# upper body back into the rebound that follows, and an 8 N, 0.1 s push, which the robot stands
# without compensation, fell it (`hurohil run push --no-push-hold`: at 2.85 s). A push shows in
# the IMU: the torso's pitch rate less the compensation's own lean rate (d theta/dt) reaches 0.67
# / 1.47 rad/s for 4 / 8 N pushes, where it stays under 0.22 on the tilting board, 0.28 in the
# 20-step walk and 0.29 in the yaw walk (over the bus). The same for roll where the roll
# compensation runs (standing): the gyro's x less -d theta_y/dt, 0.12 rad/s at most on the tilting
# board. Above PUSH_RATE_RAD_S on either axis the compensation holds both angles until PUSH_HOLD_S
# after the last sample above it.
# Over the bus (`hurohil sweep push`, standing with the ZMP at the sole centre; ZMP x error RMS
# after the push, or the fall), with the hold / the paper's compensation alone / none:
#   +-8 N: 13.9, 13.1 mm / falls at 2.85, 2.84 s / 13.7, 13.1 mm
#   +-10 N: 23.8, 19.5 mm / falls at 3.13, 3.03 s / 22.0, 19.8 mm;  12 N: falls in all three
#   4 N: 6.6 / 10.4 / 6.4 mm;  2 N (does not trip it): 5.2 / 5.2 / 3.2 mm
#   sideways (ZMP y error): +-16 N: 26.7, 27.2 mm / falls at 3.49, 3.33 s / 27.1, 26.8 mm;
#   12 N: 16.9 / 23.0 / 17.1 mm;  20 N: falls in all three
# In-process at the tilt-board's stance (ZMP 15 mm behind the centre), forward 4 and 8 N and the
# tilt-board error after the tilt: thresholds of 0.5-0.8 rad/s save both pushes and leave the
# tilt-board at 0.76 mm (the tilt never trips it), 0.4 trips on the tilt (3.69 mm), 1.0 lets
# 4 N fall. At the centred stance a 0.4 s hold let 10 N fall; 0.8 s stands, as no compensation
# does. Without a fresh IMU, or with the compensation off, there is no hold.
PUSH_RATE_RAD_S = 0.6     # torso pitch or roll rate, not the compensation's own, that trips the hold
PUSH_HOLD_S = 0.8         # s the compensation holds after the last tripping sample
PUSH_RATE_FILTER = 0.2    # per 1 ms tick: the lean rate's low-pass (~5 ms), as the torso follows


class HuroSotController:
    """Controller protocol of firmware_py.controller for seed 000."""

    name = "hurosot"
    # without FSRs the ZMP compensation holds its angles, without the IMU the push hold is off
    runs_without = frozenset({"FsrFeedback", "ImuFeedback"})

    def __init__(self, options: HuroSotOptions = HuroSotOptions(), model: RobotModel | None = None) -> None:
        self.opt = options
        self.model = model or nominal_model()
        m = self.model
        if options.motion == "walk":
            gait = options.gait if options.gait is not None else GaitParams(n_steps=options.steps)
            self.plan: GaitPlan = plan_walk(m, gait, arm_swing=options.arm_swing, feedforward=options.feedforward)
        else:
            self.plan = plan_standing(m, options.stand_s, com_x_m=options.zmp_x_m,
                                      zmp_des_xy=(options.zmp_x_m, 0.0))
        self.swing_fb = (SwingPoseFeedback(m, self.plan)
                         if options.motion == "walk" and options.swing_feedback else None)
        self.fsr = FsrZmpEstimator(m)
        motor = MotorParams.from_hardware(m.hardware)
        gains = options.pid or (walk_pid_gains() if options.motion == "walk" else stand_pid_gains())
        self.pid = JointPid(motor, gains)
        # velocity feedforward: the torque the PID's damping and the motor's back-EMF take at the
        # plan's joint speed (N m per rad/s), so that the joints do not lag the plan by
        # (kd + b_emf) / kp ~ 35 ms (D acts on the measured speed only). Walking, in-process: the
        # swing foot's lag behind the plan 32 -> 5 ms, so the legs' yaw moment comes when the
        # plan (and the arm swing that cancels it) says; plant-measured yaw peak (20 ms mean, arm
        # swing) 2700 -> 2040 kg cm^2/s^2. Standing plans have zero joint speeds: no change.
        self._qd_plan = np.gradient(self.plan.leg_q, self.plan.dt, axis=0) if options.velocity_ff else None
        self._b_ff = self.pid.kd + motor.gear ** 2 * motor.efficiency * motor.kt * motor.ke / motor.resistance
        # the run phase's whole feedforward per plan row, (N, 12) N m: b_ff qd (+ the plan's tau_ff)
        self._ff_run = None if self._qd_plan is None else (
            self._b_ff * self._qd_plan + (0.0 if self.plan.tau_ff is None else self.plan.tau_ff))
        pend_x = hip_pendulum(m, self.plan.leg_q[0]) if options.pivot == "hip" else m.upper_body_pendulum("pitch")
        self.comp_x = AxisCompensator(pend_x, CompensatorConfig.for_motion(
            options.motion, theta_max_rad=options.comp_theta_max_rad))
        self.comp_y = AxisCompensator(m.upper_body_pendulum("roll"),
                                      CompensatorConfig.for_motion(options.motion, theta_max_rad=0.35))
        # While walking the lateral ZMP swings +-40 mm from foot to foot and its error is the
        # gait's own sway dynamics, which a 20 ms waist-roll servo cannot follow: in-process, roll
        # compensation made a 4-step walk fall at the third step, pitch alone did not. So walking
        # compensates x only unless asked (the paper's experiments are x only too).
        self.roll_active = options.motion != "walk" or options.roll_compensation_walking
        self.t0_tick: int | None = None
        self.q_start: np.ndarray | None = None
        self._calib: list[np.ndarray] = []
        self.calibrated = False
        self.upper = self.plan.upper_q[0].copy()
        # after SAFE mode: () until the next update, then (tick, leg angles) where the return began
        self._resume: tuple[int, list[float]] | tuple[()] | None = None
        self.run_tick0: int | None = None
        # ZMP reaction of the compensation's own swing, per rad/s^2 of theta (x, y): the COM of
        # the swung part accelerates by l_u theta_ddot, which moves the ZMP by -(m_u/M) z l_u theta_ddot / g
        M = self.model.total_mass
        self._reaction = np.array([-(p.m_u / M) * (p.z_o + p.l_u) * p.l_u / 9.81
                                   for p in (self.comp_x.pend, self.comp_y.pend)])
        self._reaction_xy = tuple(self._reaction.tolist())
        self._theta_hist = ((0.0, 0.0),) * 3     # (x, y) compensation angles of the last 3 periods
        self._lean_rate = 0.0                    # rad/s: d theta_x/dt, low-passed (push hold)
        self._roll_rate = 0.0                    # rad/s: d theta_y/dt, the same
        self._hold_until = -1                    # tick until which the compensation holds (push)

    # ------------------------------------------------------------------ helpers
    def _phase(self, tick: int) -> str:
        dt_s = (tick - (self.t0_tick or 0)) * 1e-3
        if dt_s < self.opt.ramp_s:
            return "ramp"
        if not self.calibrated:
            return "calibrate"
        return "run"

    # ------------------------------------------------------------------ Controller protocol
    def update(self, s: Sensors) -> Command:
        if self.t0_tick is None:
            self.t0_tick = s.tick
            self.q_start = s.leg_q.copy()
            self.pid.reset(s.leg_q)
        phase = self._phase(s.tick)
        plan = self.plan
        if phase == "run":
            if self.run_tick0 is None:
                self.run_tick0 = s.tick
            i = plan.index(s.tick - self.run_tick0)
        else:
            i = 0
        q_des = plan.leg_q[i].tolist()      # python floats below: the same arithmetic, ~1 us less per op
        if phase == "run" and self.swing_fb is not None:
            corr = self.swing_fb.update(i, s.leg_q)
            if corr is not None:
                q_des = [q + c for q, c in zip(q_des, corr.tolist())]
        upper = plan.upper_q[i].copy()
        ramp_a = 1.0
        if phase == "ramp":
            a = (s.tick - self.t0_tick) * 1e-3 / self.opt.ramp_s
            ramp_a = 0.5 - 0.5 * math.cos(math.pi * min(a, 1.0))
            q_des = [(1 - ramp_a) * q0 + ramp_a * q for q0, q in zip(self.q_start.tolist(), q_des)]
        zx, zy, zmp_valid, fL, fR, pad_forces, _, _ = self.fsr.estimate_fast(s.fsr_counts, s.leg_q)
        force = fL + fR
        fsr_fresh = "FsrFeedback" not in s.stale
        zmp_valid = zmp_valid and fsr_fresh     # a stale ZMP neither drives nor shows as measured
        if phase == "calibrate" and fsr_fresh:
            self._calib.append(s.fsr_counts.copy())
            if len(self._calib) * 1e-3 >= self.opt.calib_s:
                self.fsr.calibrate(np.array(self._calib))
                self.calibrated = True
        zdx, zdy = plan.zmp_feet[i].tolist()
        holding = self._push_hold(s)
        if phase == "run" and self.opt.compensation and zmp_valid and not holding:
            # the ZMP answers an upper-body swing at once with the opposite sign (the reaction of
            # its acceleration: a zero at sqrt(g / COM height) ~ 6 rad/s), so the compensator is
            # fed the static ZMP: the measured one less the reaction of its own last commands
            (x0, y0), (x1, y1), (x2, y2) = self._theta_hist
            rx, ry = self._reaction_xy                             # rad/s^2 at T = 1 ms below
            pvx, pvy = self.fsr.pelvis_xy_floats()                 # M_B about the pivot (eq. 8)
            self.comp_x.update(zdx, zx - rx * ((x0 - 2 * x1 + x2) * 1e6), force, pvx)
            if self.roll_active:
                self.comp_y.update(zdy, zy - ry * ((y0 - 2 * y1 + y2) * 1e6), force, pvy)
        self._theta_hist = ((self.comp_x.theta, self.comp_y.theta),) + self._theta_hist[:2]
        dx, dy = self.comp_x.joint_angle, self.comp_y.joint_angle
        if self.opt.pivot == "hip":
            for j in HIP_PITCH:
                q_des[j] += dx
        else:
            upper[WAIST_PITCH] += dx
        upper[WAIST_ROLL] += dy
        self.upper = upper
        tau_ff = None                      # the plan's quasi-static torques, faded in with the ramp
        if self._ff_run is not None and phase == "run":
            tau_ff = self._ff_run[i].tolist()
        elif plan.tau_ff is not None:
            tau_ff = plan.tau_ff[i].tolist()
            if phase == "ramp":
                tau_ff = [t * ramp_a for t in tau_ff]
        if self._resume is not None:
            q_des = self._bumpless(s, q_des)
        duty = self.pid.update_list(q_des, s.leg_q.tolist(), tau_ff)
        meas = (zx, zy) if zmp_valid else (math.nan, math.nan)
        yaw = float(plan.yaw_moment[i]) if phase == "run" else 0.0
        tel = {"ZmpDesX": zdx, "ZmpDesY": zdy,
               "CompPitch": self.comp_x.theta, "CompRoll": self.comp_y.theta,
               "FsrForceSum": max(force, 0.0), "YawMomentPlanned": yaw, "GaitPhase": int(plan.phase[i])}
        if zmp_valid:
            tel.update(ZmpMeasX=zx, ZmpMeasY=zy)
        log = {"zmp_meas": meas, "zmp_des": (zdx, zdy), "theta": (self.comp_x.theta, self.comp_y.theta),
               "q_des": q_des, "fsr_force": pad_forces, "yaw_planned": yaw,
               "yaw_planned_noswing": float(plan.yaw_moment_no_swing[i]) if phase == "run" else 0.0,
               "phase_code": PHASE_CODES[phase], "push_hold": float(holding),
               "plan_index": i, "step_index": int(plan.info["step_of"][i]) if "step_of" in plan.info else 0}
        return Command(duty=duty, upper_targets=upper, telemetry=tel, log=log)

    def _push_hold(self, s: Sensors) -> bool:
        """True while the compensation holds through a push (PUSH_RATE_RAD_S above)."""
        if not (self.opt.push_hold and self.opt.compensation):
            return False
        (x0, y0), (x1, y1) = self._theta_hist[0], self._theta_hist[1]
        self._lean_rate += PUSH_RATE_FILTER * ((x0 - x1) * 1e3 - self._lean_rate)
        self._roll_rate += PUSH_RATE_FILTER * ((y0 - y1) * 1e3 - self._roll_rate)
        # pitch: the gyro's y follows +d theta_x/dt; roll (only where the roll compensation runs):
        # its x follows -d theta_y/dt (correlations +0.91 / -0.89 on the tilting board)
        pushed = (abs(float(s.gyro[1]) - self._lean_rate) > PUSH_RATE_RAD_S
                  or (self.roll_active and abs(float(s.gyro[0]) + self._roll_rate) > PUSH_RATE_RAD_S))
        if pushed and "ImuFeedback" not in s.stale:
            self._hold_until = s.tick + int(round(PUSH_HOLD_S * 1e3))
        return s.tick < self._hold_until

    def _bumpless(self, s: Sensors, q_des: list[float]) -> list[float]:
        """After SAFE mode: the joint targets start where the legs are and reach the plan's in
        RESUME_S (raised cosine), so the PIDs take over without the kick of the error the legs
        gathered while the motors braked."""
        if not self._resume:
            self._resume = (s.tick, s.leg_q.tolist())
        t0, q0 = self._resume
        a = (s.tick - t0) * 1e-3 / RESUME_S
        if a >= 1.0:
            self._resume = None
            return q_des
        w = 0.5 - 0.5 * math.cos(math.pi * a)
        return [q + w * (qd - q) for q, qd in zip(q0, q_des)]

    def safe(self, s: Sensors) -> Command:
        """Stale feedback: the H-bridges brake (duty 0 with the bridges enabled shorts the windings:
        the back-EMF damps the legs, and the robot sinks slowly instead of folding as with open
        bridges), the upper body holds, and the return to RUN is bumpless."""
        self.pid.forget_rate()
        self._resume = ()
        return Command(duty=np.zeros(len(LEG_JOINTS)), upper_targets=self.upper, enable=True)
