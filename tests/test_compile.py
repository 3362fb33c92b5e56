"""``model.compile``: the training step through ``torch.compile`` computes the eager step's loss, keeps
the checkpoint layout, and names a wrong target in one line."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from hydra.utils import instantiate

from conftest import compose_train, tiny_train_overrides
from fusionvo.builders import build_system, build_trainer


class _FirstLoss(pl.Callback):
    def __init__(self) -> None:
        self.loss: float | None = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.loss is None:
            self.loss = float(outputs["loss"])


def _first_step(tiny_dataset: Path, run_dir: Path, compile_value: str) -> tuple[float, object]:
    # one loss scale: the scales share one code path, and inductor compiles a quarter of the graph (~35 s
    # cold here instead of ~97 s)
    overrides = [*tiny_train_overrides(tiny_dataset, max_steps=1), "fusion=rgb", f"model.compile={compile_value}",
                 "model.loss.num_scales=1", "train=true", "test=false", "callbacks.last_checkpoint=null",
                 "callbacks.image_panels=null",
                 "trainer.limit_val_batches=0", "trainer.num_sanity_val_steps=0"]
    cfg = compose_train(overrides, run_dir=run_dir)
    torch.manual_seed(0)
    system = build_system(cfg)
    first = _FirstLoss()
    trainer = build_trainer(cfg)
    trainer.callbacks.append(first)
    trainer.fit(system, datamodule=instantiate(cfg.data))
    return first.loss, system


def test_a_compiled_training_step_matches_the_eager_one(tiny_dataset: Path, tmp_path: Path) -> None:
    eager_loss, eager = _first_step(tiny_dataset, tmp_path / "eager", "false")
    compiled_loss, compiled = _first_step(tiny_dataset, tmp_path / "compiled", "[loss]")
    assert list(compiled._compiled) == ["loss"] and compiled.compile_seconds is not None
    assert eager.compile_seconds is None
    # same weights, same batch: inductor's fused loops only reorder the float sums
    assert compiled_loss == pytest.approx(eager_loss, rel=1e-4)
    # the wrappers are not submodules: checkpoints of a compiled run load into an eager system
    assert list(compiled.state_dict()) == list(eager.state_dict())


def test_an_unknown_compile_target_is_one_error_naming_it(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = compose_train([*tiny_train_overrides(tiny_dataset), "model.compile=[loss,optimizer]"], run_dir=tmp_path)
    with pytest.raises(Exception, match=r"model.compile: 'optimizer' is not one of"):
        build_system(cfg)
