"""HuroSot's SAFE mode (stale feedback): the legs brake, and the return to RUN is bumpless.

Why brake: duty 0 with the H-bridges enabled shorts the windings, so the back-EMF damps the legs;
open bridges let a standing robot fold (measured with plant/faults.py, see firmware_py/pc104.py).
"""
from __future__ import annotations

import numpy as np

from firmware_py.controller import Sensors
from firmware_py.hurosot import RESUME_S, HuroSotController, HuroSotOptions


def _sensors(k: int, q: np.ndarray) -> Sensors:
    return Sensors(tick=k, t=k * 1e-3, leg_q=q.copy(), fsr_counts=np.full(8, 500), gyro=np.zeros(3),
                   acc=np.array([0.0, 0.0, 9.81]))


def test_safe_brakes_then_the_targets_blend_back_from_where_the_legs_are():
    c = HuroSotController(HuroSotOptions(motion="stand"))
    q0 = c.plan.leg_q[0].copy()
    k = 0
    for k in range(1400):                     # ramp and FSR calibration done: standing on the plan
        c.update(_sensors(k, q0))
    planned = np.array(c.update(_sensors(k + 1, q0)).log["q_des"])
    cmd = c.safe(_sensors(k + 2, q0))
    assert cmd.enable is True and not np.any(np.asarray(cmd.duty))        # brake, not coast
    assert c.pid._last is None and not any(c.pid._velocity)              # the speed estimate restarts
    sagged = q0 + 0.05                                                  # the legs moved while braking
    first = np.array(c.update(_sensors(k + 3, sagged)).log["q_des"])
    assert np.allclose(first, sagged)                                   # no step in the targets
    mid = np.array(c.update(_sensors(k + 3 + int(RESUME_S * 500), sagged)).log["q_des"])
    assert np.all(np.abs(mid - sagged) > 0.0) and np.all(np.abs(mid - planned) > 0.0)
    after = np.array(c.update(_sensors(k + 3 + int(RESUME_S * 1000), sagged)).log["q_des"])
    assert np.allclose(after, planned, atol=5e-3)                       # the plan's again (the hip pitches carry the compensation)


def test_without_fresh_fsrs_the_compensation_holds_and_no_zmp_is_reported():
    """Stale FSRs are not SAFE for HuroSot (runs_without): the legs follow the plan, the ZMP
    compensation keeps the angles it had, and no measured ZMP is shown or logged."""
    c = HuroSotController(HuroSotOptions(motion="stand"))
    assert {"FsrFeedback", "ImuFeedback"} <= c.runs_without
    q0 = c.plan.leg_q[0].copy()
    skewed = np.array([900, 900, 150, 150, 900, 900, 150, 150])   # the ZMP far off the plan's
    k = 0
    for k in range(1400):
        c.update(_sensors(k, q0))
    for k in range(1400, 1700):                                   # fresh: the compensation moves
        s = _sensors(k, q0)
        s.fsr_counts = skewed
        c.update(s)
    moved = (c.comp_x.theta, c.comp_y.theta)
    assert abs(moved[0]) > 1e-3
    for k in range(1700, 1900):                                   # the same readings, now stale
        s = _sensors(k, q0)
        s.fsr_counts, s.stale = skewed, ("FsrFeedback",)
        cmd = c.update(s)
    assert (c.comp_x.theta, c.comp_y.theta) == moved
    assert "ZmpMeasX" not in cmd.telemetry and np.all(np.isnan(cmd.log["zmp_meas"]))
    assert cmd.enable and np.any(np.asarray(cmd.duty) != 0.0)
