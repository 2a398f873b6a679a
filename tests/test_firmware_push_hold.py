"""HuroSot's push hold: a torso pitch or roll rate the compensation's own lean does not explain
holds the compensation for PUSH_HOLD_S; a stale IMU or push_hold=False leaves it running."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_py.controller import Sensors
from firmware_py.hurosot import (PUSH_HOLD_S, PUSH_RATE_FILTER, PUSH_RATE_RAD_S, HuroSotController,
                                 HuroSotOptions)

SKEWED = np.array([900, 700, 300, 150, 800, 600, 200, 100])   # the ZMP far off the plan's, in x and y


def _thetas(push_hold: bool = True, stale: tuple[str, ...] = (), rate: float = 2 * PUSH_RATE_RAD_S,
            axis: int = 1) -> list[tuple[float, float]]:
    """(theta_x, theta_y) per tick from 1500 on. The gyro reads the compensation's own lean (the
    torso following it with PUSH_RATE_FILTER's lag: +d theta_x/dt about y, -d theta_y/dt about x)
    plus `rate` about `axis` (0: x, roll; 1: y, pitch) for 10 ms at 1500 (the push)."""
    c = HuroSotController(HuroSotOptions(motion="stand", push_hold=push_hold))
    q0 = c.plan.leg_q[0].copy()
    out = []
    lean = [(0.0, 0.0), (0.0, 0.0)]                    # (theta_x, theta_y) of the last two ticks
    own = np.zeros(2)                                  # the torso's pitch and roll rates from the lean
    for k in range(1700 + int(round(PUSH_HOLD_S * 1e3))):
        own += PUSH_RATE_FILTER * ((np.array(lean[1]) - np.array(lean[0])) * 1e3 - own)
        gyro = np.array([-own[1], own[0], 0.0])
        if 1500 <= k < 1510:
            gyro[axis] += rate
        s = Sensors(tick=k, t=k * 1e-3, leg_q=q0.copy(), fsr_counts=SKEWED if k >= 1400 else np.full(8, 500),
                    gyro=gyro, acc=np.array([0.0, 0.0, 9.81]), stale=stale if k >= 1500 else ())
        c.update(s)
        lean = [lean[1], (c.comp_x.theta, c.comp_y.theta)]
        if k >= 1500:
            out.append(lean[1])
    return out


@pytest.mark.parametrize("axis", [1, 0], ids=["pitch", "roll"])
def test_a_push_holds_the_compensation_for_the_hold_time_then_it_runs_again(axis):
    th = _thetas(axis=axis)
    hold_ticks = int(round(PUSH_HOLD_S * 1e3))
    assert len(set(th[:hold_ticks + 9])) == 1                 # both angles held from the first tripping sample
    after = th[hold_ticks + 20]
    assert after[0] != th[hold_ticks + 9][0] and after[1] != th[hold_ticks + 9][1]   # free again after


def test_no_hold_without_a_push_without_the_imu_or_when_turned_off():
    baseline = _thetas(rate=0.0)
    assert baseline[100][0] != baseline[0][0] and baseline[100][1] != baseline[0][1]   # the ZMP moves both
    assert _thetas(rate=0.5 * PUSH_RATE_RAD_S) == baseline
    assert _thetas(rate=0.5 * PUSH_RATE_RAD_S, axis=0) == baseline
    assert _thetas(stale=("ImuFeedback",)) == baseline
    assert _thetas(push_hold=False) == baseline


def test_the_plots_shade_each_hold_from_its_first_to_past_its_last_tick():
    from tools.run_plots import hold_windows
    fw = {"fb_tick": np.arange(100, 110), "push_hold": np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1.0])}
    got = hold_windows(fw)
    assert [g[0] for g in got] == ["push hold"] * 3
    assert np.allclose([g[1:] for g in got], [(0.101, 0.103), (0.105, 0.106), (0.108, 0.110)])
    assert hold_windows({"fb_tick": np.arange(3)}) == []
