"""What a PC104 controller sees and returns each 1 ms tick: the seam between node I/O and algorithms.

The PC104 node reads frames, builds :class:`Sensors`, calls ``controller.update`` and writes the
:class:`Command` back as frames (ros2_control's read -> update -> write). Controllers (HuroSot,
IFPC) never touch the bus, so they are testable as plain objects.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

N_LEG = 12
N_UPPER = 16
N_FSR = 8


@dataclass
class Sensors:
    """One tick of feedback as the PC104 received it (SI units, DBC joint/pad order)."""

    tick: int                    # feedback tick k (ms)
    t: float                     # controller time in s
    leg_q: np.ndarray            # (12,) rad, encoder joint angles
    fsr_counts: np.ndarray       # (8,) 10-bit ADC counts
    gyro: np.ndarray             # (3,) rad/s, torso frame
    acc: np.ndarray              # (3,) m/s^2, torso frame
    stale: tuple[str, ...] = ()  # feedback kinds whose newest frame is older than the stale limit


@dataclass
class Command:
    """What the controller wants on the bus this tick."""

    duty: np.ndarray | list[float]          # (12,) PWM duty, -1..1 (a list of floats is fine: the node packs it)
    upper_targets: np.ndarray               # (16,) rad, sent to the Atmega every 20 ms
    enable: bool = True                     # False opens the H-bridges (coast)
    telemetry: dict[str, float] = field(default_factory=dict)   # Pc104Telemetry signals
    log: dict[str, float | np.ndarray] = field(default_factory=dict)  # per-tick firmware log


class Controller(Protocol):
    """A 1 ms controller of the PC104."""

    name: str
    # feedback kinds (DBC message names) whose loss the controller rides through, holding what
    # depends on them (sensors.stale says which are stale); any other stale kind: SAFE mode
    runs_without: frozenset[str]

    def update(self, sensors: Sensors) -> Command: ...

    def safe(self, sensors: Sensors) -> Command:
        """What to send while feedback is stale (e.g. brake: duty 0 enabled; upper body held)."""
        ...
