"""The training precision follows the machine: bf16 where it is native, fp32 where bf16 is emulated."""

from __future__ import annotations

import logging

import pytest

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
