"""Atmega: upper-body target angles -> RC servo pulse widths (limits, trims, rate limits).

Every 20 ms the Atmega turns the 16 targets from the PC104 into pulse widths: the angle is
clamped to the joint's range, its change per frame is limited to the servo's rated speed (a
target that jumps further would only make the servo lag behind; limiting it here keeps the
commanded and the real angle together and is counted, AtmegaStatus.RateLimited), then
pulse = centre + trim + direction * us_per_rad * angle, clamped to the pulse range and rounded
to whole microseconds. Values from hsrv_hardware.json["rc_servos"] (the datasheet), with two
changes a servo controller makes to it:
- the trims of this robot from its calibration table (servo_calibration.json next to this
  module, written by the bench procedure tools/calibrate_servos.py; residual about +-1 us): the
  datasheet's are nominal, each servo's horn and potentiometer put its zero elsewhere;
- each joint's angle range narrowed to what the pulse range reaches (500-2500 us at 573 us/rad
  is +-1.75 rad about the trimmed centre, less than some joints' mechanical limits): an angle
  beyond it would be commanded, rate-limited and remembered while the pulse stays clipped.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.model import UPPER_JOINTS

CALIBRATION_PATH = Path(__file__).with_name("servo_calibration.json")


@dataclass(frozen=True)
class ServoTable:
    """Per upper-body joint (16,), DBC order."""

    centre_us: np.ndarray
    us_per_rad: np.ndarray
    direction: np.ndarray
    trim_us: np.ndarray
    min_rad: np.ndarray
    max_rad: np.ndarray
    pulse_min_us: np.ndarray
    pulse_max_us: np.ndarray
    speed_rad_s: np.ndarray
    frame_period_s: float = 0.02

    @classmethod
    def from_hardware(cls, hw: dict, calibration: Path | dict[str, Any] | None = CALIBRATION_PATH
                      ) -> "ServoTable":
        """The datasheet table with the calibrated trims (a table dict or a JSON path; a missing
        file or None: the datasheet's trims) and the angle ranges the pulses reach."""
        rows = [hw["rc_servos"][n] for n in UPPER_JOINTS]
        get = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
        tb = cls(centre_us=get("pulse_centre_us"), us_per_rad=get("us_per_rad"),
                 direction=get("direction"), trim_us=get("trim_us"), min_rad=get("min_rad"),
                 max_rad=get("max_rad"), pulse_min_us=get("pulse_min_us"),
                 pulse_max_us=get("pulse_max_us"), speed_rad_s=get("speed_rad_s"),
                 frame_period_s=float(rows[0].get("frame_period_s", 0.02)))
        if isinstance(calibration, Path):
            calibration = load_calibration(calibration)
        if calibration:
            trims = calibration["trim_us"]
            tb = replace(tb, trim_us=np.array([float(trims.get(n, t)) for n, t in zip(UPPER_JOINTS, tb.trim_us)]))
        return tb.with_pulse_range_limits()

    def with_pulse_range_limits(self) -> "ServoTable":
        """The same table with min_rad/max_rad inside the angles the pulse range can command."""
        a = self.pulse_to_angle(self.pulse_min_us)
        b = self.pulse_to_angle(self.pulse_max_us)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        return replace(self, min_rad=np.clip(self.min_rad, lo, hi), max_rad=np.clip(self.max_rad, lo, hi))

    def angle_to_pulse(self, angle: np.ndarray) -> np.ndarray:
        """Pulse widths (int us) for angles (rad), range-clamped, no rate limit."""
        a = np.clip(np.asarray(angle, float), self.min_rad, self.max_rad)
        p = self.centre_us + self.trim_us + self.direction * self.us_per_rad * a
        return np.rint(np.clip(p, self.pulse_min_us, self.pulse_max_us)).astype(np.int64)

    def pulse_to_angle(self, pulse_us: np.ndarray) -> np.ndarray:
        """Inverse of angle_to_pulse (rad), for tests and telemetry."""
        return (np.asarray(pulse_us, float) - self.centre_us - self.trim_us) / (self.direction * self.us_per_rad)


DATASHEET = "datasheet"    # --servo-calibration value: the datasheet's trims, no table


def calibration_from_arg(value: str | None) -> Path | None:
    """A --servo-calibration value as ServoTable.from_hardware takes it: None (the flag not
    given) is the shipped table, "datasheet" the datasheet's trims, anything else a table file,
    which must exist (ValueError saying so)."""
    if value is None:
        return CALIBRATION_PATH
    if value == DATASHEET:
        return None
    path = Path(value)
    if not path.is_file():
        raise ValueError(f"servo calibration table {value} not found; make one with "
                         f"`python -m tools.calibrate_servos --seed N --out {value}` or pass "
                         f"--servo-calibration {DATASHEET}")
    load_calibration(path)   # malformed: its ValueError now, not in a node
    return path


def load_calibration(path: Path) -> dict[str, Any] | None:
    """The calibration table at path (None if there is none); a malformed one is a ValueError."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    try:
        cal = json.loads(text)
        if not isinstance(cal.get("trim_us"), dict):
            raise ValueError("no 'trim_us' table")
        return cal
    except (ValueError, AttributeError) as exc:
        raise ValueError(f"servo calibration {path}: {exc}") from None


class ServoMapper:
    """Stateful 20 ms mapper: remembers the last commanded angles for the rate limit."""

    def __init__(self, table: ServoTable, initial_rad: np.ndarray | None = None) -> None:
        self.table = table
        self.commanded = None if initial_rad is None else np.clip(
            np.asarray(initial_rad, float), table.min_rad, table.max_rad)
        self.rate_limited_frames = 0

    def update(self, target_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (pulses (16,) int us, commanded angles (16,) rad). The first frame (no
        history) is not rate limited."""
        t = np.asarray(target_rad, float)
        if t.shape != (len(UPPER_JOINTS),) or not np.all(np.isfinite(t)):
            raise ValueError(f"need {len(UPPER_JOINTS)} finite target angles, got {t!r}")
        tb = self.table
        a = np.clip(t, tb.min_rad, tb.max_rad)
        if self.commanded is not None:
            step = tb.speed_rad_s * tb.frame_period_s
            limited = np.clip(a, self.commanded - step, self.commanded + step)
            if np.any(limited != a):
                self.rate_limited_frames += 1
            a = limited
        self.commanded = a
        return tb.angle_to_pulse(a), a.copy()


def servo_chain_delay_s(hw: dict, dt_s: float = 0.001, slot_s: float = 0.02, velocity_lag: bool = True) -> float:
    """How long (s) an arm servo trails the angle the PC104 computed, from the datasheet: the
    target sent at tick k is latched at k+1 (one tick, dt_s), held for the 20 ms slot (a zero-order
    hold: slot_s / 2 on average), and the servo follows a moving target by its velocity lag
    (its motor's torque-speed line, tau_max / speed of drive per rad/s, over its stiffness
    p_gain: 13.3 ms for the arm servos). The IFPC (IfpcParams.servo_lead_s) and the HuroSot arm swing
    (gait.plan_walk) send their arm targets this far ahead. Measured (18 s run, trims calibrated): the servos followed the
    reference 14 ms ahead with the previous 38 ms lead, and 0.3 ms with this one (24.3 ms)."""
    rows = [hw["rc_servos"][n] for n in UPPER_JOINTS if "Shoulder" in n or "Elbow" in n]
    lag = float(np.mean([float(r["torque_limit_nm"]) / (float(r["speed_rad_s"]) * float(r["p_gain_nm_per_rad"]))
                         for r in rows]))
    return dt_s + 0.5 * slot_s + (lag if velocity_lag else 0.0)
