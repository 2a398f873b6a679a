"""HuroSot's push hold: a torso pitch rate the compensation's own lean does not explain holds the
compensation for PUSH_HOLD_S; a stale IMU or push_hold=False leaves it running."""
from __future__ import annotations

import numpy as np

from firmware_py.controller import Sensors
from firmware_py.hurosot import (PUSH_HOLD_S, PUSH_RATE_FILTER, PUSH_RATE_RAD_S, HuroSotController,
                                 HuroSotOptions)

SKEWED = np.array([900, 900, 150, 150, 900, 900, 150, 150])   # the ZMP far off the plan's


def _thetas(push_hold: bool = True, stale: tuple[str, ...] = (), rate: float = 2 * PUSH_RATE_RAD_S) -> list[float]:
    """theta_x per tick from 1500 on. The gyro reads the compensation's own lean (the torso
    following it with PUSH_RATE_FILTER's lag) plus `rate` about y for 10 ms at 1500 (the push)."""
    c = HuroSotController(HuroSotOptions(motion="stand", push_hold=push_hold))
    q0 = c.plan.leg_q[0].copy()
    out = []
    lean = [0.0, 0.0]                                  # theta_x of the last two ticks
    own = 0.0                                          # the torso's pitch rate from the lean
    for k in range(1700 + int(round(PUSH_HOLD_S * 1e3))):
        own += PUSH_RATE_FILTER * ((lean[1] - lean[0]) * 1e3 - own)
        gyro = np.array([0.0, own + (rate if 1500 <= k < 1510 else 0.0), 0.0])
        s = Sensors(tick=k, t=k * 1e-3, leg_q=q0.copy(), fsr_counts=SKEWED if k >= 1400 else np.full(8, 500),
                    gyro=gyro, acc=np.array([0.0, 0.0, 9.81]), stale=stale if k >= 1500 else ())
        c.update(s)
        lean = [lean[1], c.comp_x.theta]
        if k >= 1500:
            out.append(c.comp_x.theta)
    return out


def test_a_push_holds_the_compensation_for_the_hold_time_then_it_runs_again():
    th = _thetas()
    hold_ticks = int(round(PUSH_HOLD_S * 1e3))
    assert len(set(th[:hold_ticks + 9])) == 1                 # held from the first tripping sample
    assert th[hold_ticks + 20] != th[hold_ticks + 9]         # and free again after the last one


def test_no_hold_without_a_push_without_the_imu_or_when_turned_off():
    baseline = _thetas(rate=0.0)
    assert baseline[100] != baseline[0]                      # the skewed ZMP moves the compensation
    assert _thetas(rate=0.5 * PUSH_RATE_RAD_S) == baseline
    assert _thetas(stale=("ImuFeedback",)) == baseline
    assert _thetas(push_hold=False) == baseline


def test_the_plots_shade_each_hold_from_its_first_to_past_its_last_tick():
    from tools.run_plots import hold_windows
    fw = {"fb_tick": np.arange(100, 110), "push_hold": np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1.0])}
    got = hold_windows(fw)
    assert [g[0] for g in got] == ["push hold"] * 3
    assert np.allclose([g[1:] for g in got], [(0.101, 0.103), (0.105, 0.106), (0.108, 0.110)])
    assert hold_windows({"fb_tick": np.arange(3)}) == []
