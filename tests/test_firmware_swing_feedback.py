"""Swing-sole pose feedback: it sees a pose error in the encoders and moves only the swing leg."""
import numpy as np
import pytest

from firmware_py.gait import PHASE_DOUBLE, PHASE_SWING_L, GaitParams, plan_walk
from firmware_py.model import nominal_model
from firmware_py.swing_feedback import SwingPoseFeedback, _relative_pose


@pytest.fixture(scope="module")
def setup():
    model = nominal_model()
    plan = plan_walk(model, GaitParams(n_steps=2))
    return model, plan, SwingPoseFeedback(model, plan)


def _mid_swing_row(plan):
    rows = np.flatnonzero(plan.phase == PHASE_SWING_L)
    return int(rows[len(rows) // 2])


def test_a_low_swing_sole_is_raised_by_the_swing_leg_only(setup):
    model, plan, _ = setup
    fb = SwingPoseFeedback(model, plan)
    i = _mid_swing_row(plan)
    q = plan.leg_q[i].copy()
    q[3] += 0.01                 # the left (swing) knee off its plan: the sole's height changes
    h_plan = _relative_pose(model, plan.leg_q[i], 0).translation[2]
    h_meas = _relative_pose(model, q, 0).translation[2]
    corr = None
    for _ in range(10):          # tau = 10 ms: after 10 ticks of the same error, all of it
        corr = fb.update(i, q)
    assert corr is not None
    assert np.all(corr[6:] == 0.0), "the stance leg is not touched"
    moved = _relative_pose(model, plan.leg_q[i] + corr, 0)
    # the correction moves the planned pose by the measured error, the other way
    assert moved.translation[2] - h_plan == pytest.approx(h_plan - h_meas, rel=0.05)


def test_no_correction_outside_single_support_and_it_fades(setup):
    model, plan, _ = setup
    fb = SwingPoseFeedback(model, plan)
    double = int(np.flatnonzero(plan.phase == PHASE_DOUBLE)[0])
    assert fb.update(double, plan.leg_q[double] + 0.05) is None
    i = _mid_swing_row(plan)
    q = plan.leg_q[i].copy()
    q[4] += 0.02
    for _ in range(20):
        fb.update(i, q)
    assert np.abs(fb.error).max() > 0
    end = int(np.flatnonzero(plan.phase == PHASE_SWING_L)[-1]) + 1
    for k in range(60):          # 60 ms of double support: faded to nothing
        out = fb.update(end + k, plan.leg_q[end + k])
    assert out is None and not fb.error.any()


def test_on_plan_gives_no_correction(setup):
    model, plan, fb = setup
    rows = np.flatnonzero(plan.phase == PHASE_SWING_L)
    for i in rows[:100]:
        corr = fb.update(int(i), plan.leg_q[i])
    assert np.abs(corr).max() < 1e-12


def test_on_plan_the_sole_is_taken_below_the_plan_before_touch_down_only(setup):
    """LAND_BELOW_M: the last LAND_RAMP_S of a swing the height target goes below the plan, so
    legs that follow their targets lower the sole by up to that much, and by nothing before."""
    model, plan, _ = setup
    fb = SwingPoseFeedback(model, plan, land_below_m=3e-4, land_ramp_s=0.05)
    rows = np.flatnonzero(plan.phase == PHASE_SWING_L)
    lowered, corr = [], np.zeros(12)
    for i in rows:
        q = plan.leg_q[i] + corr                     # the legs on last tick's targets
        lowered.append(_relative_pose(model, plan.leg_q[i], 0).translation[2]
                       - _relative_pose(model, q, 0).translation[2])
        out = fb.update(int(i), q)
        corr = np.zeros(12) if out is None else out
    lowered = np.array(lowered)
    assert np.abs(lowered[:-60]).max() < 1e-9                  # before the ramp: on plan
    assert 1.5e-4 < lowered[-1] <= 3e-4 * 1.05                 # at touch-down: most of 0.3 mm
    assert np.all(np.diff(lowered[-50:]) >= -1e-9)              # going down all the ramp
