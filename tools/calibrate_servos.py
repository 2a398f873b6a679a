"""Bench calibration of the upper-body RC servos' trims: the Atmega's calibration table.

Why: an RC servo's zero differs from the datasheet's by its horn seating and potentiometer offset
(the plant's builds: up to +-8 us, ~14 mrad), and it reports no position, so no controller can
see it at run time. A team measures it once per robot and stores it in the servo controller's
table (firmware_py/servo_calibration.json, read by firmware_py.servo_map.ServoTable).

Procedure (one robot build = one plant seed; the robot stands, legs held by the joint PIDs):
 1. for each group of joints, two poses that load every joint of the group by gravity, once in
    each direction, about the same amount (POSE_PAIRS: shoulders +-0.3 rad fore/aft with straight
    arms and rolls +-0.15 rad; the elbows bent 0.6 rad with the forearm 0.3 rad behind or ahead
    of vertical; the upper-arm yaws +-0.3 rad with the arms forward and the forearms up; the waist
    +-0.06 rad). Why loaded: an RC servo has a deadband (4 us, 7 mrad) in which it only brakes,
    so a joint with no load rests anywhere in it, and the smallest load (a lean, its own trim
    error off the vertical) creeps it to one edge within a second. Loaded, it rests at
    target - (tau / k + deadband) on the load's side, and the mean over the two poses cancels
    the deadband, the sag and its stiffness spread; the nominal model's sag is subtracted first
    so that the two loads need not be equal;
 2. each pose is commanded through the Atmega's mapper with the datasheet trims and held
    settle_s; then each joint is read with a digital protractor (the plant's true joint angle
    quantised to its 0.1 deg resolution: the only instrument that sees an RC servo's angle);
 3. trim = datasheet trim - direction * us_per_rad * (measured - expected), per servo.
Joints left out keep the datasheet trim: the neck yaw, wrist rolls and grippers (their axes hang
vertical or carry almost nothing in any pose the standing robot can take, and none of them moves
the hand points). Residual calibration error: the protractor's +-0.05 deg (+-0.5 us), the
residual sway and the asymmetry of the two loads, about +-1-2 us. The robot standing is what a
team has (no fixed-base jig in this plant).

    python -m tools.calibrate_servos [--seed 0] [--out firmware_py/servo_calibration.json]
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from firmware_py.joint_pid import JointPid, MotorParams, PidGains
from firmware_py.model import UPPER_JOINTS, nominal_model
from firmware_py.servo_map import CALIBRATION_PATH, ServoMapper, ServoTable
from plant.hardware import PlantConfig, PlantHardware

PROTRACTOR_RESOLUTION_RAD = math.radians(0.1)
SLOT = 20


# (pose +, pose -, joints measured): angles in rad on top of the standing pose
POSE_PAIRS: list[tuple[dict[str, float], dict[str, float], tuple[str, ...]]] = [
    ({"LShoulderPitch": 0.3, "RShoulderPitch": 0.3, "LShoulderRoll": 0.15, "RShoulderRoll": 0.15},
     {"LShoulderPitch": -0.3, "RShoulderPitch": -0.3, "LShoulderRoll": -0.15, "RShoulderRoll": -0.15},
     ("LShoulderPitch", "RShoulderPitch", "LShoulderRoll", "RShoulderRoll")),
    ({"LShoulderPitch": 0.9, "RShoulderPitch": 0.9, "LElbowPitch": -0.6, "RElbowPitch": -0.6},
     {"LShoulderPitch": 0.3, "RShoulderPitch": 0.3, "LElbowPitch": -0.6, "RElbowPitch": -0.6},
     ("LElbowPitch", "RElbowPitch")),
    ({"LShoulderPitch": -1.4, "RShoulderPitch": -1.4, "LElbowPitch": -1.3, "RElbowPitch": -1.3,
      "LUpperArmYaw": 0.3, "RUpperArmYaw": 0.3},
     {"LShoulderPitch": -1.4, "RShoulderPitch": -1.4, "LElbowPitch": -1.3, "RElbowPitch": -1.3,
      "LUpperArmYaw": -0.3, "RUpperArmYaw": -0.3},
     ("LUpperArmYaw", "RUpperArmYaw")),
    ({"WaistPitch": 0.06, "WaistRoll": 0.06, "NeckPitch": 0.3},
     {"WaistPitch": -0.06, "WaistRoll": -0.06, "NeckPitch": -0.3},
     ("WaistPitch", "WaistRoll", "NeckPitch")),
]


def calibrate(seed: int = 0, settle_s: float = 1.0, move_s: float = 0.6,
              resolution_rad: float = PROTRACTOR_RESOLUTION_RAD) -> dict[str, Any]:
    """Run the bench procedure on plant build `seed`; returns the calibration table (dict)."""
    robot = nominal_model()
    hw_data = robot.hardware
    table = ServoTable.from_hardware(hw_data, calibration=None)       # datasheet trims
    home = robot.standing_upper_q.copy()
    mapper = ServoMapper(table, initial_rad=home)
    base = np.array([0.0, 0.0, robot.standing_base_height])
    com = robot.com(robot.q_full(robot.standing_leg_q, home, base))
    tau_ff = robot.static_leg_torques(robot.standing_leg_q, home, base, com[:2], 0.5)
    pid = JointPid(MotorParams.from_hardware(hw_data), PidGains(kd=1.0))
    rs = [hw_data["rc_servos"][n] for n in UPPER_JOINTS]
    k = np.array([float(r["p_gain_nm_per_rad"]) for r in rs])
    db = np.array([float(r["deadband_us"]) / float(r["us_per_rad"]) for r in rs])
    iv = robot.upper_idx_q - 1

    def expected(pose: np.ndarray) -> np.ndarray:
        """Where a servo commanded to pose rests by the nominal model: sag and deadband on the
        load's side (torso upright)."""
        g = pin.computeGeneralizedGravity(robot.model, robot.data,
                                          robot.q_full(robot.standing_leg_q, pose, base))[iv]
        return pose - g / k - np.sign(g) * db

    plant = PlantHardware(PlantConfig(scenario="flat", seed=seed))
    errs: dict[str, list[float]] = {n: [] for n in UPPER_JOINTS}
    tick = 0
    try:
        pid.reset(plant.read_encoders())

        def hold(target: np.ndarray, seconds: float) -> None:
            nonlocal tick
            for _ in range(int(round(seconds / plant.DT))):
                q = plant.read_encoders()
                plant.set_dc_duty(np.clip(pid.update(robot.standing_leg_q, q, tau_ff), -1, 1))
                if tick % SLOT == 0:
                    pulses, _ = mapper.update(target)
                    plant.latch_servo_pulses(pulses)
                plant.step()
                tick += 1

        hold(home, 0.5)
        for plus, minus, joints in POSE_PAIRS:
            for offsets in (plus, minus):
                pose = home.copy()
                for n, a in offsets.items():
                    pose[UPPER_JOINTS.index(n)] += a
                hold(pose, move_s + settle_s)
                read = np.round(plant.ground_truth().upper_q / resolution_rad) * resolution_rad
                err = read - expected(table.pulse_to_angle(table.angle_to_pulse(pose)))
                for n in joints:
                    errs[n].append(float(err[UPPER_JOINTS.index(n)]))
            hold(home, move_s)
        fell = bool(plant.ground_truth().fell)
    finally:
        plant.close()
    trims, measured = {}, {}
    for i, n in enumerate(UPPER_JOINTS):
        if errs[n]:
            e = float(np.mean(errs[n]))                  # true angle - commanded angle (rad)
            measured[n] = round(e * 1e3, 2)
            trims[n] = round(float(table.trim_us[i] - table.direction[i] * table.us_per_rad[i] * e), 1)
    return {
        "robot": f"HSR-V plant build, seed {seed}",
        "procedure": "tools/calibrate_servos.py: loaded pose pairs (POSE_PAIRS), protractor "
                     f"{math.degrees(resolution_rad):.2f} deg, settle {settle_s} s",
        "residual_us": 2.0,
        "fell": fell,
        "trim_us": trims,
        "measured_error_mrad": measured,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="plant build to calibrate (default 0)")
    ap.add_argument("--out", type=Path, default=CALIBRATION_PATH)
    args = ap.parse_args(argv)
    cal = calibrate(args.seed)
    if cal["fell"]:
        print("the robot fell during the calibration: table not written")
        return 1
    args.out.write_text(json.dumps(cal, indent=1) + "\n")
    print(f"wrote {args.out}: " + ", ".join(f"{n} {v:+.1f}" for n, v in cal["trim_us"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
