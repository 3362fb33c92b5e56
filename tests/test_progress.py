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


def test_the_plan_logs_a_progress_line_every_every_s_seconds(caplog: pytest.LogCaptureFixture,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Output that goes to a file has no live bar: the plan's progress lines say the step and time left."""
    from types import SimpleNamespace

    from fusionvo.callbacks import progress

    now = [0.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    plan = progress.RunPlan(estimate_after=3, every_s=10.0)
    plan.total = 20
    trainer = SimpleNamespace(is_global_zero=True, global_step=0, val_check_interval=None,
                              check_val_every_n_epoch=1, accelerator=SimpleNamespace())
    caplog.set_level("INFO", logger=progress.__name__)
    for step in range(1, 20):
        plan.on_train_batch_start(trainer)
        now[0] += 2.0  # 2 s a step
        trainer.global_step = step
        plan.on_train_batch_end(trainer, None)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0].startswith("estimate: 2.00 s a step, 34 s for the 17 steps left")  # after step 3
    progress_lines = [line for line in lines if line.startswith("progress:")]
    # every 10 s (5 steps) after the estimate: steps 8, 13, 18; none at the end
    assert [line.split(",")[0] for line in progress_lines] == [
        "progress: step 8/20 (40 %)", "progress: step 13/20 (65 %)", "progress: step 18/20 (90 %)"]
    assert "2.00 s a step, 24 s left" in progress_lines[0]
