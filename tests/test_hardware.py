"""One recipe on every machine: the composed config does not depend on the CPU; runs record the CPU kind."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from conftest import compose_train
from fusionvo.utils import hardware, provenance


@pytest.mark.parametrize("experiment,schedule", [
    ("synthetic_quick", (330, [220], 110, 2e-4)),
    ("fusion_study", (700, [450], 140, 1e-4)),
    ("depth_pretrain", (3400, [2600], 300, 1e-4)),
])
def test_an_experiment_composes_to_one_config_whatever_the_cpu(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, experiment: str, schedule: tuple) -> None:
    composed = {}
    for native in (True, False):
        monkeypatch.setattr(hardware, "native_bf16", lambda accelerator, native=native: native)
        composed[native] = compose_train([f"experiment={experiment}"], run_dir=tmp_path)
    assert provenance.config_hash(composed[True]) == provenance.config_hash(composed[False])
    cfg = composed[False]
    assert cfg.trainer.precision == "32-true"
    max_steps, milestones, every, lr = schedule
    assert (cfg.trainer.max_steps, list(cfg.model.scheduler.milestones), cfg.trainer.val_check_interval,
            cfg.model.optimizer.lr) == (max_steps, milestones, every, lr)
    # checkpoints at each validation, the lr drop before the end; a job's last step is validated
    assert cfg.callbacks.last_checkpoint.every_n_train_steps == every and milestones[0] < max_steps
    assert experiment == "depth_pretrain" or max_steps % every == 0


def test_bf16_is_an_opt_in_that_changes_the_experiment(tmp_path: Path) -> None:
    fp32 = compose_train(["experiment=synthetic_quick"], run_dir=tmp_path)
    bf16 = compose_train(["experiment=synthetic_quick", "trainer.precision=bf16-mixed"], run_dir=tmp_path)
    assert bf16.trainer.precision == "bf16-mixed" and bf16.trainer.max_steps == fp32.trainer.max_steps
    assert provenance.config_hash(bf16) != provenance.config_hash(fp32)


def test_the_precision_gets_one_line_where_another_would_run_faster(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def lines(native: bool, precision: str) -> list[logging.LogRecord]:
        monkeypatch.setattr(hardware, "native_bf16", lambda accelerator: native)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger=hardware.__name__):
            hardware.warn_if_slow_precision("cpu", precision)
        return list(caplog.records)

    emulated = lines(False, "bf16-mixed")
    assert [r.levelno for r in emulated] == [logging.WARNING] and "many times slower" in emulated[0].getMessage()
    native_fp32 = lines(True, "32-true")
    assert [r.levelno for r in native_fp32] == [logging.INFO] and "bf16-mixed" in native_fp32[0].getMessage()
    assert lines(True, "bf16-mixed") == [] and lines(False, "32-true") == []


def test_the_cpu_isa_tells_avx2_only_from_bf16_machines() -> None:
    assert provenance.cpu_isa("processor : 0\nflags : fpu sse avx2 fma\n") == ["AVX2"]
    amx = "flags : avx2 avx512f avx512bw avx512_bf16 amx_bf16 amx_tile\n"
    assert provenance.cpu_isa(amx) == ["AMX", "AVX-512 bf16", "AVX-512", "AVX2"]
    assert provenance.cpu_isa("no flags here") == []
    assert provenance.hardware()["cpu_isa"] == provenance.cpu_isa()


def test_a_run_record_names_the_cpu_kind_and_the_precision(tmp_path: Path) -> None:
    from fusionvo.run_record import RunRecord

    record = RunRecord.of_config(compose_train(["experiment=synthetic_quick"], run_dir=tmp_path))
    made = record.provenance
    assert made["hardware"]["precision"] == "32-true" and made["hardware"]["cpu_isa"] == provenance.cpu_isa()
    assert made["code_digest"] == provenance.code_digest()


def test_the_code_digest_follows_the_code_and_configs_only(tmp_path: Path) -> None:
    (tmp_path / "src" / "fusionvo").mkdir(parents=True)
    (tmp_path / "conf").mkdir()
    (tmp_path / "src" / "fusionvo" / "a.py").write_text("x = 1\n")
    (tmp_path / "conf" / "train.yaml").write_text("seed: 0\n")
    first = provenance.code_digest.__wrapped__(tmp_path)
    (tmp_path / "README.md").write_text("prose\n")  # not training code
    (tmp_path / "src" / "fusionvo" / "notes.txt").write_text("not python\n")
    assert provenance.code_digest.__wrapped__(tmp_path) == first
    (tmp_path / "conf" / "train.yaml").write_text("seed: 1\n")
    assert provenance.code_digest.__wrapped__(tmp_path) != first


def test_the_config_hash_covers_every_option_but_the_declared_neutral_ones(tmp_path: Path) -> None:
    base = compose_train(["experiment=synthetic_quick"], run_dir=tmp_path)
    reference = provenance.config_hash(base)
    neutral = ["logger=many", "callbacks.progress_bar=null", "callbacks.image_panels.every_n_steps=7", "debug=true",
               "skip_completed=true", "resume_interrupted=true"]
    for override in neutral:
        assert provenance.config_hash(compose_train(["experiment=synthetic_quick", override], run_dir=tmp_path)) == reference, override
    # any other key, a new one included, is part of the identity: no list to register it in
    for override in ["model.pose_init=null", "+model.some_new_option=false", "model.depth_net.normalize_input=fixed",
                     "seed=1", "model.compile=true"]:
        changed = compose_train(["experiment=synthetic_quick", override], run_dir=tmp_path)
        same_values = override in ("model.pose_init=null", "model.depth_net.normalize_input=fixed")
        assert (provenance.config_hash(changed) == reference) == same_values, override
    # a run dir elsewhere (another checkout) keeps the hash
    moved = compose_train(["experiment=synthetic_quick"], run_dir=tmp_path / "elsewhere")
    assert provenance.config_hash(moved) == reference
