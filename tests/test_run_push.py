"""The push hold (firmware_py/hurosot.py, not in the papers) end to end: `hurohil run push` (8 N on
the torso for 0.1 s at 2 s, the ZMP at the sole centre), plant and firmware in their own processes
over the embedded bus."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def test_the_push_hold_keeps_the_pushed_robot_up_where_the_papers_compensation_alone_falls(hurohil_run, tmp_path):
    held = hurohil_run(tmp_path / "held", "push", "--duration", "4", "--no-plots")
    bare = hurohil_run(tmp_path / "bare", "push", "--duration", "4", "--no-plots", "--no-push-hold")
    assert held["fell"] is False and bare["fell"] is True
    assert held["zmp_x_err_rms_mm"] is not None and held["zmp_x_err_rms_mm"] < 25.0
    fw = np.load(tmp_path / "held" / "pc104.npz")
    t_hold = fw["fb_tick"][fw["push_hold"] > 0] * 1e-3
    assert 2.0 <= t_hold.min() <= 2.15 and t_hold.max() <= 3.8    # from the push, for a while only
    assert held["push_hold_ms"] == len(t_hold) and bare["push_hold_ms"] == 0
    assert not np.load(tmp_path / "bare" / "pc104.npz")["push_hold"].any()


def test_a_walk_pushed_in_single_support_walks_on_and_one_pushed_at_the_end_of_a_swing_falls(hurohil_run, tmp_path):
    """`hurohil run walk-push`: 8 N for 0.1 s in step 2's single support (3.5 s) is ridden out;
    at 3.0 s, the end of step 1's swing, the robot falls in step 2, and metrics say so."""
    on = hurohil_run(tmp_path / "on", "walk-push", "--no-plots")
    off = hurohil_run(tmp_path / "off", "walk-push", "--no-plots", "--param", "time_s=3.0")
    assert on["fell"] is False and on["steps"] == 4 and on["push_hold_ms"] > 0
    assert off["fell"] is True and 3.1 < off["fell_at_s"] < 4.6
    assert off["steps"] == 1         # the steps finished before the fall, not the 4 the plan played
    assert abs(off["heading_drift_deg"]) < 10    # up to the fall, not the fallen base's spin


def test_steps_taken_counts_the_steps_finished_before_a_fall():
    from tools.run_metrics import steps_taken
    tick = np.arange(1000.0)                                   # 1 s; steps of 0.2 s from 0.1 s
    step = np.where(tick < 100, -1, np.minimum((tick - 100) // 200, 3))
    plan = np.minimum(tick, 900.0)                             # the plan ends at 0.9 s
    fw = {"fb_tick": tick, "step_index": step, "plan_index": plan}
    assert steps_taken(fw, None) == 4
    assert steps_taken(fw, 0.05) == 0 and steps_taken(fw, 0.35) == 1    # fell in step 0 / step 1
    assert steps_taken(fw, 0.95) == 4                          # fell after the plan's end
    fw["step_index"] = np.where(tick == 50, np.nan, step)      # a SAFE tick logs NaN
    assert steps_taken(fw, 0.35) == 1
