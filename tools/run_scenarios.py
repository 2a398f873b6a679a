"""The experiments `hurohil run` knows: which plant scenario, which firmware motion, how long, judged how.

Each is one of the papers' experiments (seed 000 section 4; seed 001 section 4). The plant side
and the firmware side are chosen separately, as a lab would set up a robot on a board and then
load a program into it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class RunScenario:
    name: str
    description: str
    plant_scenario: str
    plant_params: dict[str, Any]
    duration_s: float
    motion: str                                  # firmware gait player: stand | walk
    controller: str = "hurosot"
    firmware_args: dict[str, Any] = field(default_factory=dict)
    settle_s: float = 1.0                        # ZMP error is judged from here on (see metrics)

    def judged_from_s(self) -> float:
        """Start of the window the ZMP error is judged over."""
        p = self.plant_params
        if self.plant_scenario == "tilt-board":
            end = float(p.get("start_s", 2.0)) + float(p.get("angle_deg", 5.0)) / float(p.get("rate_deg_s", 2.5))
            return end + self.settle_s
        return self.settle_s


TILT = {"angle_deg": 5.0, "start_s": 2.0, "rate_deg_s": 2.5}
STARTUP_S = 1.2          # the PC104's ramp to the plan's first posture and FSR calibration
IFPC_STARTUP_S = 1.8     # the IFPC wrapper's ramp (1 s) and settle (0.8 s): firmware_py.ifpc_controller.IfpcOptions
IFPC_SCENARIO_S = 18.0   # seed 001 section 4: the run ends at 18 s of the IFPC's scenario time


def walk_s(steps: int) -> float:
    """Sim time a walk of `steps` needs: start-up, the plan (settle + shift at both ends, one
    supporting time per step; firmware_py.gait.GaitParams defaults) and 0.5 s standing after."""
    return STARTUP_S + 2 * (0.5 + 0.8) + steps * 0.8 + 0.5

SCENARIOS: dict[str, RunScenario] = {s.name: s for s in (
    RunScenario("tilt-board", "seed 000 Figs. 6-7: standing on a board that tilts 5 deg from ~2 s; "
                "pre-designed ZMP 15 mm behind the sole centre", "tilt-board", TILT, 8.0, "stand"),
    RunScenario("stand", "standing on flat ground (sanity run)", "flat", {}, 4.0, "stand"),
    RunScenario("yaw", "seed 000 Figs. 4-5: the Table 1 gait, yaw moment with and without arm swing",
                "flat", {}, walk_s(4), "walk", firmware_args={"steps": 4}),
    RunScenario("walk", "20 steps on flat ground with compensation and arm swing", "flat", {},
                walk_s(20), "walk", firmware_args={"steps": 20}),
    RunScenario("push", "standing with the ZMP at the sole centre, pushed on the torso (8 N, 0.1 s): "
                "stands, the compensation held through the push; --no-push-hold (the paper's "
                "compensation alone) falls on the rebound",
                "push", {}, 5.0, "stand", firmware_args={"zmp_x_mm": 0.0}),
    RunScenario("walk-push", "the yaw scenario's 4 steps, pushed forward on the torso (8 N, 0.1 s) at "
                "3.5 s, in step 2's single support: walks on; `--param time_s=...` moves the push "
                "through the gait (8 N at 3.0 s, the end of step 1's swing, falls)",
                "push", {"time_s": 3.5}, walk_s(4), "walk", firmware_args={"steps": 4}),
    RunScenario("ifpc-ellipse", "seed 001 section 4 at HSR-V scale: CoM ellipse, hands on circles "
                "from 4 s, CoM still from 12 s, 18 s after a 1.8 s start-up",
                "flat", {}, IFPC_STARTUP_S + IFPC_SCENARIO_S, "stand", controller="ifpc",
                settle_s=IFPC_STARTUP_S),
)}


def get_scenario(name: str) -> RunScenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}") from None
