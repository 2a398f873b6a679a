"""The Inertial Forces Posture Controller of seed 001 on the PC104: the node-facing wrapper.

firmware_py/ifpc.py is the algorithm (pure, over the firmware's Pinocchio model); this module
turns it into a Controller of firmware_py.controller for the 1 ms loop:

Phases: ``ramp`` (0 .. ramp_s) moves the legs from where the encoders say they are, and the arms
from the Atmega's power-on pose, to the IFPC start pose (the standing pose with the pelvis moved
so that the CoM is over the feet centre, arms bent forward: ARM_POSE); ``settle`` (.. + settle_s)
holds it while the servos arrive and the sway dies out, averaging the FSRs over its last calib_s
to scale their gains to the model's weight; ``run`` resets the IFPC in the start pose (the
world = feet frame is fixed there) and plays the ifpc-ellipse motion from its start; the joint
PIDs track the IFPC's integrated leg references (velocity feed-forward through kd, quasi-static
torques of the start pose as feed-forward).

The arms' actual motion: the PC104 runs a copy of the Atmega's servo mapper (same table: the
datasheet with this robot's calibrated trims, firmware_py/servo_calibration.json; same power-on
angles; the same targets, updated on the ticks the node sends them, pc104.UPPER_PERIOD_TICKS),
so it knows the range-clamped, rate-limited angles the servos are commanded. The sequence is
exact in both modes (the node sends UpperBodyTarget(k) on every computed tick k % 20 == 0 and the
Atmega answers each); its timing is exact in lockstep (latched at k+1), in real time the plant
latches when the ServoPulse arrives, typically 1-2 ticks later. The targets are
 - sent ahead by the arm chain's delay (servo_chain_delay_s: latch, 20 ms hold, servo velocity
   lag; 24.3 ms), from the IFPC's arm reference and its velocity and acceleration;
 - offset by each servo's expected sag: the gravity holding torque at this posture over its
   stiffness, plus its deadband on the load's side, toward the band's middle when the load is
   too small to decide the side (servo_deadband_creep_s).
The IFPC is given the angles the servos are expected to reach, from ifpc_servo.ServoMotionEstimator
over the commanded angles less those offsets (see IfpcOptions).

What the hand error of the 18 s run is made of (issue 6, measured with the plant's truth through
the firmware's kinematics; before -> after this design): servo trims 11-16 mrad on the shoulder
pitches and upper-arm yaws (-> calibrated, +-1 us); the servos led the arm reference by 14 ms
(38 ms lead -> 24.3 ms); yaw targets flipping by 2 deadbands (-> middle of the band); the
elbows' deadband side while they swing (-> side of load plus speed term); the legs' tracking
error moving the torso (-> hands' base from the encoders, IfpcParams.hand_base). What remains
(max ~3.1 mm): deadband free play of the joints no load presses to one side, chiefly the waist
roll (an inverted pendulum: it rests at a band edge, -8 mrad, both hands ~1.6 mm sideways, and
the hanging arms' rolls follow it; closing a loop on it, even on the plant's true angle, made it
hunt across the band: 18.6 mrad std, hand max 9 mm), and the 1 us pulse resolution (1.7 mrad).

Fault (diag["fault"], e.g. the legs near a singularity): the controller stops calling the IFPC
for good and holds the leg references where the IFPC brought them to rest, arms held; the fault
is logged (``fault``, phase_code 3) and the telemetry stops showing a desired ZMP. Holding the
posture with the motors is safer for a standing robot than opening the H-bridges, which drops it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from firmware_py.controller import Command, Sensors
from firmware_py.fsr_zmp import FsrZmpEstimator
from firmware_py.ifpc import IfpcController, IfpcParams, ifpc_start_pose
from firmware_py.ifpc_model import UPPER_JOINTS, IfpcModel
from firmware_py.ifpc_servo import ServoMotionEstimator
from firmware_py.servo_map import servo_chain_delay_s
from firmware_py.leg_ik import legs_ik
from firmware_py.joint_pid import JointPid, MotorParams, PidGains
from firmware_py.model import RobotModel, nominal_model
from firmware_py.pc104 import UPPER_PERIOD_TICKS     # the node sends UpperBodyTarget on these ticks
from firmware_py.servo_map import CALIBRATION_PATH, ServoMapper, ServoTable

# The arms' start pose (rad; ifpc.IFPC_ARM_POSE is shoulder 0.3, elbow -1.5). The hand circles
# are fixed in the world while the shoulders ride the CoM ellipse, so the elbows swing by more
# than 1 rad, and the elbow servos' pulse range (500-2500 us at 573 us/rad) ends at -1.73 rad,
# well before the joint's -2.2 rad limit. From -1.5 the Atmega's pulses saturated and the hands
# left their circles by 13 mm; with the upper arms 0.7 rad forward and the elbows at -1.22 they
# stay within the pulse range and clear of the straight-arm singularity (elbow >= -0.4 rad) over
# the 18 s run (model-only sweep, then bus runs: hand error max 15.7 -> 5.05 mm).
ARM_POSE: dict[str, float] = {"LShoulderPitch": -0.7, "LElbowPitch": -1.22,
                              "RShoulderPitch": -0.7, "RElbowPitch": -1.22}
PHASES = {"ramp": 0, "settle": 1, "run": 2, "fault": 3}


@dataclass(frozen=True)
class IfpcOptions:
    """Start-up and servo-loop settings of the PC104 wrapper (s, N m s/rad)."""
    ramp_s: float = 1.0
    settle_s: float = 0.8            # servos arrive in ~0.25 s; the rest lets the sway die out
    # the Atmega's trim table the mirror must use (servo_map.calibration_from_arg; None: datasheet)
    servo_calibration: Path | None = CALIBRATION_PATH
    calib_s: float = 0.2             # FSR gain calibration: the last calib_s of the settle phase
    pid_kd: float = 1.0              # as the HuroSot controller: damps the ankle sway
    velocity_feedforward: bool = True   # kd * dq_ref: the D term then acts on the velocity error
    servo_load_compensation: bool = True   # targets offset by the servos' gravity sag + deadband
    # ... and by their velocity lag (torque-speed line) instead of leading the targets by it
    # (servo_chain_delay_s then leaves it out): off, in an 18 s run (trims exact) the hand
    # error max was 4.43 mm with it against 4.17 mm with the lead
    servo_rate_compensation: bool = False
    # the deadband's side under small loads (see _servo_offset; 0: the sign of the load): with the
    # sign, the upper-arm yaws' near-zero gravity torque flipped their targets by 2 deadbands
    # (14 mrad) whenever its sign did; 18 s run, trims exact: hand error max 4.17 -> 3.48 mm
    servo_deadband_creep_s: float = 0.1
    # ... and from the load plus the motor's speed term (see _servo_offset): the elbows' drive
    # changes sign while they swing; 18 s run: hand error max 3.53 -> 3.07 mm, RMS 2.20 -> 2.07
    servo_deadband_rate_side: bool = True
    arm_pose: dict[str, float] = field(default_factory=lambda: dict(ARM_POSE))
    # start pose CoM x over the feet centre (m; None: the standing pose's, 12 mm ahead with these
    # arms): the ZMP swings ~+-10 mm about it and the pads reach +-35 mm, so centred is the margin
    com_x_m: float | None = 0.0
    # The arms' motion estimate from the commanded angles (ifpc_servo.ServoMotionEstimator), two
    # bandwidths: the plant's servos led IfpcParams' default 40 rad/s estimate by ~30 ms and a
    # 100 rad/s one by 12-16 ms (bus runs, shoulders and elbows, best alignment), so the angles
    # come from a 250 rad/s estimate; its velocity and acceleration are too rough for the
    # momentum terms of eq. 19 (ZMP margin 21 -> 0 mm in an 18 s run), they come from 100 rad/s.
    servo_angle_bandwidth_rad_s: float = 250.0
    servo_rate_bandwidth_rad_s: float = 100.0
    # servo_lead_s None: the arm chain's own delay from the datasheet (servo_chain_delay_s)
    params: IfpcParams = field(default_factory=lambda: IfpcParams(servo_bandwidth_rad_s=100.0))


class IfpcPc104Controller:
    """Controller protocol (firmware_py.controller) running the IFPC of seed 001."""

    name = "ifpc"
    runs_without = frozenset({"ImuFeedback"})   # not read; the FSR forces are (SAFE without them)

    def __init__(self, options: IfpcOptions | None = None, robot: RobotModel | None = None,
                 model: IfpcModel | None = None) -> None:
        import hsrv_description
        self.opt = options or IfpcOptions()
        self.robot = robot or nominal_model()
        self.model = model or IfpcModel.from_urdf(hsrv_description.urdf_path())
        hw = self.robot.hardware
        params = self.opt.params
        if params.servo_lead_s is None:
            lead = servo_chain_delay_s(hw, params.dt, params.servo_slot_s,
                                       velocity_lag=not self.opt.servo_rate_compensation)
            params = dataclasses.replace(params, servo_lead_s=lead)
        self.ifpc = IfpcController(self.model, params)
        self.leg_q0, self.upper_q0 = ifpc_start_pose()
        for name, val in self.opt.arm_pose.items():
            self.upper_q0[UPPER_JOINTS.index(name)] = val
        if self.opt.com_x_m is not None:
            self.leg_q0 = self._legs_for_com_x(self.opt.com_x_m)
        self.upper_power_on = self.robot.standing_upper_q.copy()
        # the Atmega's mapper, mirrored (tools/cmd_firmware.py builds the Atmega's the same way)
        self.mapper = ServoMapper(ServoTable.from_hardware(hw, self.opt.servo_calibration),
                                  initial_rad=self.upper_power_on)
        self.commanded = self.upper_power_on.copy()
        # the servos' stiffness and deadband (datasheet): a servo holding a load torque tau
        # settles tau / k + deadband short of its target, on the load's side
        rs = [hw["rc_servos"][n] for n in UPPER_JOINTS]
        self._servo_k = np.array([float(r["p_gain_nm_per_rad"]) for r in rs])
        self._servo_db = np.array([float(r["deadband_us"]) / float(r["us_per_rad"]) for r in rs])
        self._gdata = self.model.model.createData()
        self._servo_damp = np.array([float(r["torque_limit_nm"]) / float(r["speed_rad_s"]) for r in rs])
        creep = max(self.opt.servo_deadband_creep_s, 1e-9)
        self._servo_side_tau = self._servo_damp * 2.0 * self._servo_db / creep
        self._offset = np.zeros(len(UPPER_JOINTS))       # added to the targets sent this slot
        self._offset_sent = np.zeros(len(UPPER_JOINTS))  # ... to those the mapper now holds
        self.fsr = FsrZmpEstimator(self.robot)
        self.pid = JointPid(MotorParams.from_hardware(hw), PidGains(kd=self.opt.pid_kd))
        # quasi-static torques of the start pose (gravity and the ground's load, half on each
        # foot at the CoM): the PID's integrator need not build them up
        base = np.array([0.0, 0.0, self.robot.standing_base_height])   # x: the CoM shift is small
        com = self.robot.com(self.robot.q_full(self.leg_q0, self.upper_q0, base))
        self.tau_static = self.robot.static_leg_torques(self.leg_q0, self.upper_q0, base, com[:2], 0.5)
        self.t0_tick: int | None = None
        self.q_start: np.ndarray | None = None
        self.run_tick0: int | None = None
        self._calib: list[np.ndarray] = []
        self.calibrated = False
        self.fault: str | None = None
        self.q_hold: np.ndarray | None = None
        self.upper = self.upper_power_on.copy()          # last targets sent (with the offset)
        self._upper_want = self.upper.copy()              # ... and the angles they are for
        self._nan2 = np.full(2, math.nan)
        self._nan3 = np.full(3, math.nan)
        self._nan6 = np.full(6, math.nan)

    # ------------------------------------------------------------------ helpers
    def _legs_for_com_x(self, com_x_m: float) -> np.ndarray:
        """Leg angles of the standing pose with the pelvis moved fore/aft (soles where they are,
        hip height kept) until the model CoM, start arms included, is at com_x_m (feet frame)."""
        r = self.robot
        fy = r.leg_geometry.hip_y
        pel = np.array([0.0, 0.0, r.standing_base_height])
        feet = np.array([0.0, fy, 0.0]), np.array([0.0, -fy, 0.0])
        q = self.leg_q0
        for _ in range(20):
            q = legs_ik(r.leg_geometry, feet[0] - pel, feet[1] - pel)
            dx = float(r.com(r.q_full(q, self.upper_q0, pel))[0]) - com_x_m
            if abs(dx) < 1e-7:
                break
            pel = pel - np.array([dx, 0.0, 0.0])
        return q

    def _phase(self, tick: int) -> str:
        if self.fault is not None:
            return "fault"
        dt_s = (tick - (self.t0_tick or 0)) * 1e-3
        if dt_s < self.opt.ramp_s:
            return "ramp"
        if dt_s < self.opt.ramp_s + self.opt.settle_s or not self.calibrated:
            return "settle"
        return "run"

    def _servo_offset(self, leg_q: np.ndarray, upper_q: np.ndarray) -> np.ndarray:
        """Target offsets (16,) rad that put loaded servos where they are asked to be: the
        holding torque of gravity at this posture (nominal model, torso upright) over the
        servo's stiffness, plus its deadband on the side of the servo's drive. What it cannot
        know: the arms' inertial load and where an unloaded servo sits in its deadband (the trims
        are calibrated: servo_map)."""
        m = self.model
        q = m.configuration(pin.SE3.Identity(), leg_q, upper_q)
        tau = pin.computeGeneralizedGravity(m.model, self._gdata, q)[m.upper_iv]
        if self.opt.servo_rate_compensation:
            # the servo motor's torque-speed line costs (tau_max / speed) omega of drive: a
            # servo moving at omega needs that torque on top of the load's, so it trails its
            # target by it over its stiffness, and its deadband sits on the side of the sum
            tau = tau + self._servo_damp * self._servo_rate()
        drive = tau
        if self.opt.servo_deadband_rate_side and not self.opt.servo_rate_compensation:
            # a moving servo's drive is the load's plus its motor's speed term: the sign of the
            # sum puts the deadband (the lead already covers the speed term's sag)
            drive = tau + self._servo_damp * self._servo_rate()
        if self.opt.servo_deadband_creep_s > 0:
            # inside its deadband a servo only brakes, so a load creeps it across the band at
            # tau / damping: a load too small to do that within the creep time leaves the side
            # unknown, and the offset moves toward the middle of the band
            side = np.clip(drive / self._servo_side_tau, -1.0, 1.0)
        else:
            side = np.sign(drive)
        return tau / self._servo_k + side * self._servo_db

    def _servo_rate(self) -> np.ndarray:
        """The speeds (16,) rad/s the servos should move at over the coming slot: the IFPC's arm
        reference velocity (zero before the run and for the joints it does not move)."""
        rate = np.zeros(len(UPPER_JOINTS))
        if self.run_tick0 is not None and self.fault is None:
            ifpc = self.ifpc
            h = 0.5 * UPPER_PERIOD_TICKS * 1e-3
            rate[ifpc._arm_u] = ifpc.arm_dq + h * ifpc.arm_ddq
        return rate

    def _send_upper(self, tick: int, leg_q: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """The upper-body targets for the node (offset for the servos' load), and the mirror of
        what the Atmega will command for them (from the next tick on)."""
        if tick % UPPER_PERIOD_TICKS != 0:
            return upper + self._offset
        if self.opt.servo_load_compensation:
            self._offset = self._servo_offset(leg_q, upper)
        sent = upper + self._offset
        pulses, _ = self.mapper.update(sent)
        # what the servos are told is the pulse: an angle beyond the pulse range is clipped there
        self.commanded = self.mapper.table.pulse_to_angle(pulses)
        self._offset_sent = self._offset.copy()
        return sent

    @property
    def commanded_actual(self) -> np.ndarray:
        """The angles the servos are expected to reach for what the Atmega commands: the
        commanded angles less the load offset that was added to them."""
        return self.commanded - self._offset_sent

    # ------------------------------------------------------------------ Controller protocol
    def update(self, s: Sensors) -> Command:
        if self.t0_tick is None:
            self.t0_tick = s.tick
            self.q_start = s.leg_q.copy()
            self.pid.reset(s.leg_q)
        phase = self._phase(s.tick)
        zmp = self.fsr.estimate(s.fsr_counts, s.leg_q)
        force = zmp.total_force
        log: dict[str, float | np.ndarray] = {}
        grf_des = self._nan3
        zmp_des = self._nan2
        tau_ff = self.tau_static
        dq_ref = None
        if phase == "ramp":
            a = (s.tick - self.t0_tick) * 1e-3 / self.opt.ramp_s
            ra = 0.5 - 0.5 * math.cos(math.pi * min(a, 1.0))
            q_des = (1 - ra) * self.q_start + ra * self.leg_q0
            upper = (1 - ra) * self.upper_power_on + ra * self.upper_q0
            tau_ff = ra * self.tau_static
        elif phase == "settle":
            q_des = self.leg_q0.copy()
            upper = self.upper_q0.copy()
            since = (s.tick - self.t0_tick) * 1e-3 - self.opt.ramp_s
            if since >= self.opt.settle_s - self.opt.calib_s:
                self._calib.append(np.asarray(s.fsr_counts).copy())
                if since >= self.opt.settle_s - 1e-9 and self._calib:
                    self.fsr.calibrate(np.array(self._calib))
                    self.calibrated = True
        elif phase == "fault":
            q_des = self.q_hold
            upper = self._upper_want
        else:
            if self.run_tick0 is None:
                self.run_tick0 = s.tick
                self.ifpc.reset(self.leg_q0, self.upper_q0, s.t)
                p = self.opt.params
                self.servo_angle = ServoMotionEstimator(self.upper_q0, p.dt, p.servo_slot_s,
                                                        self.opt.servo_angle_bandwidth_rad_s, p.servo_speed_rad_s)
                self.servo_rate = ServoMotionEstimator(self.upper_q0, p.dt, p.servo_slot_s,
                                                       self.opt.servo_rate_bandwidth_rad_s, p.servo_speed_rad_s)
            cmd_act = self.commanded_actual
            uq = self.servo_angle.update(cmd_act)[0]
            _, udq, uddq = self.servo_rate.update(cmd_act)
            fsr_f = zmp.pad_forces
            out = self.ifpc.update(s.t, {"upper_q": uq, "upper_dq": udq, "upper_ddq": uddq, "leg_q": s.leg_q,
                                         "fsr_forces": fsr_f})
            q_des = out.leg_q_ref
            upper = out.upper_q_target
            fault = out.diag.get("fault")
            if fault:
                self.fault = str(fault)
                self.q_hold = out.leg_q_ref.copy()
                phase = "fault"
            else:
                dq_ref = out.leg_dq_ref
                grf_des = out.grf_des[:3]
                zmp_des = out.zmp_des
                d = out.diag
                log = {"grf_model": out.grf_model[:3], "tau_y_des": float(out.grf_des[4]), "com_des": d["com_des"], "com_model": d["com_model"],
                       "hands_active": bool(d["hands_active"]),
                       "torso_rot_err": d["torso_rot_err"], "upper_q_est": d["upper_q_est"]}
                hd = d["hand_des"]
                if hd:
                    log["hand_des"] = np.concatenate([hd["left"], hd["right"]])
                    he = d["hand_est"]
                    log["hand_est"] = np.concatenate([he["left"], he["right"]])
        if "hand_des" not in log:
            log["hand_des"] = self._nan6
            log["hand_est"] = self._nan6
        for k in ("com_des", "com_model", "grf_model"):
            log.setdefault(k, self._nan3)
        self._upper_want = upper
        upper = self._send_upper(s.tick, np.asarray(q_des, float), upper)
        self.upper = upper
        if dq_ref is not None and self.opt.velocity_feedforward:
            tau_ff = tau_ff + self.pid.kd * dq_ref
        duty = self.pid.update(q_des, s.leg_q, tau_ff)
        meas = zmp.zmp_xy if zmp.valid else self._nan2
        tel = {"FsrForceSum": max(force, 0.0), "GaitPhase": PHASES[phase]}
        if np.isfinite(zmp_des).all():
            tel.update(ZmpDesX=float(zmp_des[0]), ZmpDesY=float(zmp_des[1]))
        if zmp.valid:
            tel.update(ZmpMeasX=float(meas[0]), ZmpMeasY=float(meas[1]))
        log.update({"zmp_meas": meas, "zmp_des": np.asarray(zmp_des, float), "grf_des": np.asarray(grf_des, float),
                    "grf_z_fsr": force, "q_des": np.asarray(q_des, float), "fsr_force": zmp.pad_forces,
                    "upper_commanded": self.commanded_actual, "phase_code": PHASES[phase],
                    "fault": self.fault is not None,
                    "run_t": (s.tick - self.run_tick0) * 1e-3 if self.run_tick0 is not None else math.nan})
        return Command(duty=duty, upper_targets=upper, telemetry=tel, log=log)

    def safe(self, s: Sensors) -> Command:
        """Stale feedback: brake (duty 0, bridges enabled), upper body held (HuroSotController.safe)."""
        self.pid.forget_rate()
        return Command(duty=np.zeros(12), upper_targets=self.upper, enable=True)
