"""The run's plan and ETA: the remaining time counts the steps left and the validations among them."""

from __future__ import annotations

import pytest

from fusionvo.callbacks.progress import StepClock, format_duration


def test_the_eta_is_the_median_step_after_warm_up_times_the_steps_left_plus_the_validations_left() -> None:
    clock = StepClock(warmup=1)
    clock.steps.seconds.extend([9.0, 2.0, 4.0, 3.0])  # the first one warms up: median of 2, 4, 3 is 3
    clock.validations.seconds.extend([10.0, 20.0])  # 15 s a validation
    assert clock.seconds_per_step() == 3.0
    # 330 steps, 100 done, validation every 110: 230 steps left and validations at 110, 220, 330 (3 - 0)
    assert clock.remaining(100, 330, 110) == pytest.approx(230 * 3.0 + 3 * 15.0)
    assert clock.remaining(330, 330, 110) == 0.0
    assert StepClock().remaining(0, 330, 110) is None  # nothing measured yet


def test_durations_read_in_the_largest_units() -> None:
    assert [format_duration(s) for s in (7.2, 95.0, 3725.0, 86400.0)] == ["7 s", "1 min 35 s", "1 h 02 min", "24 h 00 min"]
