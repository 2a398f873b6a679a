"""--feedforward reaches the PC104's controller from `hurohil run` and `hurohil firmware`."""
from pathlib import Path

import numpy as np

from firmware_py.gait import FEEDFORWARDS
from tools.cli import build_parser
from tools.cmd_firmware import FEEDFORWARDS as CLI_FEEDFORWARDS
from tools.cmd_firmware import build_controller, controller_argv
from tools.run_job import Job, RunOptions
from tools.run_scenarios import get_scenario


def test_the_cli_offers_the_planner_s_feedforwards():
    assert CLI_FEEDFORWARDS == FEEDFORWARDS


def test_run_passes_it_to_the_firmware_and_the_firmware_to_its_planner(tmp_path: Path):
    job = Job(RunOptions(scenario=get_scenario("yaw"), out=tmp_path, feedforward="dynamic"))
    cmd = job._firmware_cmd("pc104")
    assert cmd[cmd.index("--feedforward") + 1] == "dynamic"
    assert "--feedforward" not in Job(RunOptions(scenario=get_scenario("yaw"), out=tmp_path))._firmware_cmd("pc104")

    parser = build_parser()
    args = parser.parse_args(["firmware", "--motion", "walk", "--steps", "1", "--feedforward", "dynamic"])
    assert controller_argv(args)[-2:] == ["--feedforward", "dynamic"]
    dynamic = build_controller(args)
    static = build_controller(parser.parse_args(["firmware", "--motion", "walk", "--steps", "1"]))
    assert dynamic.opt.feedforward == "dynamic" and static.opt.feedforward == "static"
    # the same walk, other torques: the inverse dynamics adds the lateral force of the sway (N m)
    assert np.array_equal(dynamic.plan.leg_q, static.plan.leg_q)
    assert np.abs(dynamic.plan.tau_ff - static.plan.tau_ff)[:, [1, 7]].max() > 0.1
