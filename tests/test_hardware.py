"""The training precision follows the machine: bf16 where it is native, fp32 where bf16 is emulated."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from conftest import compose_train
from fusionvo.study import compose_pretrain_config, depth_start_fingerprint
from fusionvo.utils import hardware


def _cpu_precision(monkeypatch: pytest.MonkeyPatch, native: bool) -> str:
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: native)
    return str(compose_pretrain_config(["trainer=cpu"]).trainer.precision)


def test_the_cpu_trainer_picks_bf16_only_where_the_cpu_has_native_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _cpu_precision(monkeypatch, native=True) == "bf16-mixed"
    assert _cpu_precision(monkeypatch, native=False) == "32-true"
    # an explicit choice is kept whatever the machine
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: False)
    assert compose_pretrain_config(["trainer=cpu", "trainer.precision=bf16-mixed"]).trainer.precision == "bf16-mixed"


def test_a_bf16_machine_keeps_the_fingerprints_of_runs_made_before_the_automatic_choice(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # cached depth starts and recorded jobs were made with an explicit bf16-mixed: the resolved config is
    # the same there, so they stay valid; an fp32 machine gets a start of its own
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: True)
    explicit = depth_start_fingerprint(compose_pretrain_config(["trainer.precision=bf16-mixed"]))
    assert depth_start_fingerprint(compose_pretrain_config()) == explicit
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: False)
    assert depth_start_fingerprint(compose_pretrain_config()) != explicit


def test_bf16_asked_for_on_a_cpu_that_emulates_it_gets_one_warning(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: False)
    with caplog.at_level(logging.INFO, logger=hardware.__name__):
        hardware.warn_if_slow_precision("cpu", "bf16-mixed")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "trainer.precision=bf16-mixed" in warnings[0].getMessage()
    caplog.clear()
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: True)
    with caplog.at_level(logging.INFO, logger=hardware.__name__):
        hardware.warn_if_slow_precision("cpu", "bf16-mixed")
    assert not caplog.records


@pytest.mark.parametrize("native,precision,budget", [(True, "bf16-mixed", (700, 450, 140, 1e-4)),
                                                     (False, "32-true", (330, 220, 110, 2e-4))])
def test_make_trains_step_budget_fits_the_precision_the_machine_trains_in(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, native: bool, precision: str, budget: tuple) -> None:
    monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: native)
    cfg = compose_train(["experiment=synthetic_quick"], run_dir=tmp_path)
    assert cfg.trainer.precision == precision
    max_steps, lr_drop, every, lr = budget
    assert (cfg.trainer.max_steps, list(cfg.model.scheduler.milestones), cfg.trainer.val_check_interval,
            cfg.model.optimizer.lr) == (max_steps, [lr_drop], every, lr)
    assert cfg.callbacks.image_panels.every_n_steps == cfg.callbacks.last_checkpoint.every_n_train_steps == every
    # the last step is validated, and the lr drop comes before it
    assert max_steps % every == 0 and lr_drop < max_steps
    # an explicit precision picks its own row, whatever the machine
    other = "32-true" if native else "bf16-mixed"
    explicit = compose_train(["experiment=synthetic_quick", f"trainer.precision={other}"], run_dir=tmp_path)
    assert explicit.trainer.max_steps == (330 if native else 700)
    # the study gives every variant the full 700 steps on any machine; the depth start keeps its own
    study = compose_train(["experiment=fusion_study"], run_dir=tmp_path)
    assert (study.trainer.max_steps, list(study.model.scheduler.milestones), study.trainer.val_check_interval,
            study.model.optimizer.lr) == (700, [450], 140, 1e-4)
    start = compose_train(["experiment=depth_pretrain"], run_dir=tmp_path)
    assert (start.trainer.max_steps, list(start.model.scheduler.milestones), start.trainer.val_check_interval,
            start.model.optimizer.lr) == (3400, [2600], 300, 1e-4)
    # one override sets a whole other budget
    longer = compose_train(["experiment=synthetic_quick",
                            "step_budget.selected={max_steps:1400,lr_drop:1000,validate_every:140,lr:1e-4}"], run_dir=tmp_path)
    assert (longer.trainer.max_steps, list(longer.model.scheduler.milestones), longer.trainer.val_check_interval,
            longer.callbacks.last_checkpoint.every_n_train_steps, longer.model.optimizer.lr) == (1400, [1000], 140, 140, 1e-4)


def test_precision_bits_names_the_budget_row_of_every_lightning_precision() -> None:
    assert {p: hardware.precision_bits(p) for p in ("bf16-mixed", "bf16-true", "16-mixed", "16-true", "bf16", "16")} == {
        p: "16-bit" for p in ("bf16-mixed", "bf16-true", "16-mixed", "16-true", "bf16", "16")}
    assert {hardware.precision_bits(p) for p in ("32-true", "32", "64-true", "64", 32)} == {"32-bit"}
