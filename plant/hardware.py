"""The plant hardware facade: the robot's drivers and sensors around one PyBullet world. No bus code.

Changes against /work/notes/interfaces.md: none to this API. Section 1 detail: in
hsrv_hardware.json "standing_pose" is {"joints": {28 names: rad}, "base_height_m", "base_xyz_m",
"hip_height_m", "base_link"} (hsrv_description.standing_pose() returns the joint dict).
GroundTruth.zmp_xy is NaN while nothing touches the ground (e.g. tick 0, before the first step).

API (contract of /work/notes/interfaces.md section 3; additions only, nothing changed):
    PlantConfig(scenario="flat", scenario_params={}, seed=0, mass_scale=1.0, friction=None,
                fsr_gain=1.0, gui=False)
    PlantHardware(config)                 robot in the standing pose, on the ground, tick 0
      .tick                               physics ticks done; sim time = tick * DT
      .set_dc_duty(duty (12,), enable=True)   -1..1, held until changed; clears a DC safe mode
      .set_dc_safe("brake" | "coast")
      .latch_servo_pulses(pulses_us (16,))     one pulse per 20 ms slot (first of a slot acts
                                               now, a later one waits for the next slot)
      .set_servo_safe("hold" | "limp")         cleared by latch_servo_pulses
      .step()                             advance DT: motors, servos, scenario, physics, sensors
      .read_encoders() -> (12,) rad       quantised by the 51200-count encoders
      .read_fsr_adc()  -> (8,) int        ADC counts, DBC pad order
      .read_imu()      -> (gyro (3,) rad/s, accel (3,) m/s^2), torso frame
      .ground_truth()  -> GroundTruth     (plant/ground_truth.py; extra fields board_angle,
                                           base_ang_vel)
      .ground_truth_flat() -> tuple       the same as measure_flat's plain floats (addition)
      .close()
    Additions: .params (PlantParams: this build's true values), .world, .dc_mode / .servo_mode
    ("run" | "brake" | "coast" / "run" | "hold" | "limp"), .total_mass (kg), .time (s),
    .servo_latches (pulses taken), .dc_current() (12,) A.
Bad configuration raises ValueError with a one-line message (the CLI turns it into a UserError).

One tick: the servos take a pending pulse if their slot has come; motor and servo torques are
computed from the joint state sampled at the end of the previous tick; the scenario acts; physics
steps 1 ms; then every sensor is sampled once (noise drawn every tick, whether read or not, so
the same seed gives the same readings tick for tick). The per-tick path runs on plain floats and
asks PyBullet four things (torques, step, joint states, link states + contacts: World.read);
the encoder reading, a pure function of the joint angles, is made when read.
The wrist rolls and grippers are kinematic (plant/world.py KINEMATIC_SERVOS): ServoBank.advance
moves them with no load each tick and the World reports those angles in its 28-joint lists;
torques go only to the 24 simulated joints (World.q_sim / qd_sim, act_idx order).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

import hsrv_description
from plant.dc_motor import BRAKE, COAST, DcMotorBank, Encoder
from plant.fsr import FsrBoard
from plant.ground_truth import FLAT_FELL, GroundTruth, contact_links, measure, measure_flat, touched_ground
from plant.imu import Imu
from plant.params import PlantParams, make_params
from plant.scenarios import make_scenario
from plant.servo import HOLD, LIMP, ServoBank
from plant.world import World

FALL_CHECK_TICKS = 10   # contact-based fall check every 10 ms (ground_truth() checks too)


@dataclass
class PlantConfig:
    """How to build the plant: scenario, seed of the part spread and noise, perturbations."""
    scenario: str = "flat"
    scenario_params: dict = field(default_factory=dict)
    seed: int = 0
    mass_scale: float = 1.0
    friction: float | None = None
    fsr_gain: float = 1.0
    gui: bool = False


class PlantHardware:
    """The HSR-V's hardware in PyBullet, stepped 1 ms at a time."""

    DT = 0.001

    def __init__(self, config: PlantConfig) -> None:
        self.config = config
        if int(config.seed) < 0:
            raise ValueError(f"seed must be >= 0, got {config.seed}")
        if not (0.2 <= float(config.mass_scale) <= 5.0):
            raise ValueError(f"mass_scale must be in 0.2..5, got {config.mass_scale}")
        if config.friction is not None and not (0.0 < float(config.friction) <= 5.0):
            raise ValueError(f"friction must be in (0, 5], got {config.friction}")
        if not (0.1 <= float(config.fsr_gain) <= 10.0):
            raise ValueError(f"fsr_gain must be in 0.1..10, got {config.fsr_gain}")
        sp = dict(config.scenario_params or {})
        self.scenario = make_scenario(config.scenario, sp)
        hw = hsrv_description.load_hardware()
        self.params: PlantParams = make_params(config.seed, config.fsr_gain, spread=not sp.get("nominal", False), hw=hw)
        p = self.params
        armature = dict(zip(p.leg_joints, p.dc.j_reflected))
        armature.update(zip(p.upper_joints, p.servo.j_reflected))
        link_scale = sp.get("link_mass_scale") or {}
        if not isinstance(link_scale, dict):
            raise ValueError(f"link_mass_scale must map link names to factors, got {link_scale!r}")
        for name, f in link_scale.items():
            try:
                ok = 0.1 <= float(f) <= 10.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"link_mass_scale[{name!r}] must be a number in 0.1..10, got {f!r}")
        self.world = World(hw, dt=self.DT, gui=config.gui, armature=armature,
                           rotor_gear=dict(zip(p.leg_joints, p.dc.n.tolist())), mass_scale=float(config.mass_scale),
                           link_mass_scale=link_scale, friction=config.friction, floor=self.scenario.floor)
        bad = set(link_scale) - set(self.world.link_index)
        if bad:
            self.world.close()
            raise ValueError(f"link_mass_scale names unknown links {sorted(bad)}")
        self.scenario.setup(self.world)
        pose = hw["standing_pose"]["joints"]
        self.dc = DcMotorBank(p.dc)
        self.encoder = Encoder(p.dc.counts_per_rev)
        self.servo = ServoBank(p.servo, np.array([pose[n] for n in p.upper_joints]),
                               kinematic=[p.upper_joints.index(n) for n in self.world.kinematic])
        if [p.upper_joints[i] for i in self.servo.kin] != list(self.world.kinematic):
            raise RuntimeError("servo and world disagree on the order of the kinematic servos")
        self.world.kinematic_q, self.world.kinematic_qd = self.servo.kin_q[:], self.servo.kin_qd[:]
        self.fsr = FsrBoard(p.fsr, p.rng_fsr)
        self.imu = Imu(p.imu, p.rng_imu, self.DT)
        torso_com = pb.getDynamicsInfo(self.world.robot, self.world.torso, physicsClientId=self.world.cid)[3]
        self._imu_com_offset = (p.imu.position - np.array(torso_com)).tolist()   # IMU point from the torso COM
        self.tick = 0
        self._fell = False
        self._sample()

    # ---- commands -------------------------------------------------------------------------
    def set_dc_duty(self, duty: np.ndarray | list[float], enable: bool = True) -> None:
        """PWM duty -1..1 for the 12 leg motors (DBC leg order, an array or a list of floats);
        held until changed."""
        self.dc.set_duty(duty, enable)

    def set_dc_safe(self, mode: str) -> None:
        """Put the H-bridges in 'brake' (windings shorted) or 'coast' (open)."""
        self.dc.set_safe(mode)

    def latch_servo_pulses(self, pulses_us: np.ndarray) -> None:
        """Offer 16 pulse widths (us, DBC upper-body order) to the servos at this tick."""
        self.servo.latch(pulses_us, self.tick)

    def set_servo_safe(self, mode: str) -> None:
        """'hold' (keep driving to the last target) or 'limp' (no torque)."""
        self.servo.set_safe(mode)

    # ---- time -----------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one tick (1 ms)."""
        w = self.world
        self.servo.on_tick(self.tick)
        q, qd = w.q_sim, w.qd_sim               # plain floats, the simulated joints: numpy overhead dominated
        tau = self.dc.torque_list(qd[:12]) + self.servo.torque_list(q[12:], qd[12:])
        w.kinematic_q, w.kinematic_qd = self.servo.advance(self.DT)   # the wrists and grippers, no load
        self.scenario.before_step(w, self.tick * self.DT)
        w.apply_torques(tau)
        w.step()
        self.tick += 1
        self._sample()

    def _sample(self) -> None:
        """Sample every sensor once after the step (noise drawn every tick, read or not)."""
        w = self.world
        w.read()
        self._fsr_counts = self.fsr.sample(w.pad_force_list)
        self._enc = None                        # a pure function of q: made when read
        s = w.torso_state
        m = pb.getMatrixFromQuaternion(s[1], physicsClientId=w.cid)
        v, om = s[6], s[7]
        ox, oy, oz = self._imu_com_offset
        r = (m[0] * ox + m[1] * oy + m[2] * oz, m[3] * ox + m[4] * oy + m[5] * oz,
             m[6] * ox + m[7] * oy + m[8] * oz)                # IMU point = COM + r (world)
        v_imu = (v[0] + om[1] * r[2] - om[2] * r[1], v[1] + om[2] * r[0] - om[0] * r[2],
                 v[2] + om[0] * r[1] - om[1] * r[0])
        self.imu.sample(m, v_imu, om)
        if not self._fell and self.tick % FALL_CHECK_TICKS == 0:
            self._fell = touched_ground(w, contact_links(w))

    # ---- sensors --------------------------------------------------------------------------
    def _encoder_list(self) -> list[float]:
        if self._enc is None:                   # a pure function of q: made when first read
            self._enc = self.encoder.read_list(self.world.q_list[:12])
        return self._enc

    def read_encoders(self) -> np.ndarray:
        return np.array(self._encoder_list())

    def read_fsr_adc(self) -> np.ndarray:
        return np.array(self._fsr_counts, dtype=np.int64)

    def read_imu(self) -> tuple[np.ndarray, np.ndarray]:
        return self.imu.read()

    def read_feedback(self) -> tuple[list[float], list[int], list[float]]:
        """The three feedback frames' payloads as fresh plain lists: encoders (12, rad), FSR ADC
        counts (8) and IMU (gyro xyz rad/s, accel xyz m/s^2): the plant node's per-tick path,
        where building numpy arrays only to unpack them again cost ~10 us a tick."""
        return list(self._encoder_list()), list(self._fsr_counts), self.imu.read_list()

    def ground_truth(self) -> GroundTruth:
        gt = measure(self.world, self.tick * self.DT, self.world.pad_force, self._fell,
                     self.scenario.board_angle(self.world))
        self._fell = gt.fell
        return gt

    def ground_truth_flat(self) -> tuple:
        """ground_truth()'s numbers as plant.ground_truth.measure_flat's tuple of plain floats
        (the plant node's per-tick log path: no arrays, no dataclass)."""
        f = measure_flat(self.world, self.world.pad_force_list, self._fell, self.scenario.board_angle(self.world))
        self._fell = f[FLAT_FELL]
        return f

    # ---- extras ---------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self.tick * self.DT

    @property
    def total_mass(self) -> float:
        return self.world.total_mass

    @property
    def dc_mode(self) -> str:
        return {BRAKE: "brake", COAST: "coast"}.get(self.dc.mode, "run")

    @property
    def servo_mode(self) -> str:
        return {HOLD: "hold", LIMP: "limp"}.get(self.servo.mode, "run")

    @property
    def servo_latches(self) -> int:
        return self.servo.latches

    def dc_current(self) -> np.ndarray:
        return self.dc.current.copy()

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> "PlantHardware":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
