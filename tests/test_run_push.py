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
