"""No fault leaves a file that stops the next run: the one checkpoint loader and the atomic writers.

Every checkpoint fusionvo reads goes through :func:`fusionvo.checkpoint.read_checkpoint`: a truncated
file, one that is no checkpoint, another project's or one of the wrong fusion is one ``CheckpointError``
line naming the file, whichever entry reads it. Every file a later run reads is written through
:mod:`fusionvo.utils.atomic`: a writer killed mid-write (simulated by making it raise) or a full disk
leaves the previous file whole and no temporary file beside it. Cheap: small hand-made checkpoints and a
toy Lightning module; the real training runs are in test_interrupts.py.
"""

from __future__ import annotations

import builtins
import errno
from collections.abc import Callable
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

from fusionvo.callbacks import AtomicModelCheckpoint, LastCheckpoint
from fusionvo.checkpoint import (
    CheckpointError,
    check_run_checkpoint,
    load_depth_init,
    load_model_checkpoint,
    load_pose_init,
    read_checkpoint,
)
from fusionvo.utils import atomic
from fusionvo.utils.atomic import WriteError

META = {"pose_net": {"name": "rgb", "height": 64, "width": 192}, "depth_net": {}, "image_size": [64, 192]}


class Killed(BaseException):
    """What a kill does to a writer: it stops mid-write, whatever the code around it catches."""


def fusionvo_checkpoint(path: Path, resumable: bool = True, name: str = "rgb") -> Path:
    """A small file of fusionvo's layout (a Lightning training checkpoint when ``resumable``)."""
    checkpoint = {"state_dict": {"depth_net.w": torch.arange(4096.0), "pose_net.w": torch.ones(8)},
                  "fusionvo": {**META, "pose_net": {**META["pose_net"], "name": name}}, "epoch": 0, "global_step": 3}
    if resumable:
        checkpoint.update(optimizer_states=[], loops={}, lr_schedulers=[], callbacks={})
    torch.save(checkpoint, path)
    return path


@pytest.fixture
def bad_files(tmp_path: Path) -> dict[str, Path]:
    good = fusionvo_checkpoint(tmp_path / "good.ckpt")
    files = {"truncated": tmp_path / "truncated.ckpt", "notes": tmp_path / "notes.ckpt",
             "empty": tmp_path / "empty.ckpt", "list": tmp_path / "list.ckpt"}
    files["truncated"].write_bytes(good.read_bytes()[:1000])
    files["notes"].write_text("my notes, not a checkpoint\n")
    files["empty"].write_bytes(b"")
    torch.save([1, 2, 3], files["list"])
    return files


def _resume_point(path: Path) -> None:
    from fusionvo.run_record import prepare_resume

    prepare_resume(path.parent, path, keep_curve=False)


def _convert_input(path: Path) -> None:
    from fusionvo.convert import convert_mlfvo

    for name in ("encoder.pth", "depth.pth", "pose.pth"):
        (path.parent / name).write_bytes(path.read_bytes())
    convert_mlfvo(path.parent, "multi_layer")


def _imagenet_weights(path: Path) -> None:
    from fusionvo.models.resnet import ResNetTrunk, load_torchvision_resnet18

    load_torchvision_resnet18(ResNetTrunk(), path)


READERS: dict[str, Callable[[Path], object]] = {
    "odometry ckpt=": load_model_checkpoint,
    "train ckpt_path=": lambda path: check_run_checkpoint(path, fusion="rgb", resume=True),
    "model.depth_init=": lambda path: load_depth_init(nn.Identity(), path),
    "model.pose_init=": lambda path: load_pose_init(nn.Identity(), path),
    "resume_interrupted": _resume_point,
    "convert src=": _convert_input,
    "ImageNet weights": _imagenet_weights,
}
EXPECTED = {
    "truncated": "is truncated or not a zip archive (torch.load: PytorchStreamReader failed reading zip archive",
    "notes": "is not a checkpoint: no torch zip archive",
    "empty": "is not a checkpoint: the file is empty",
    "list": "is not a checkpoint: it holds a list, not a dict",
}


def one_line_error(call: Callable[[], object]) -> str:
    with pytest.raises(CheckpointError) as caught:
        call()
    message = str(caught.value)
    assert isinstance(caught.value, ValueError) and "\n" not in message, message
    return message


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("kind", EXPECTED)
def test_a_broken_file_is_one_line_naming_it_whichever_entry_reads_it(
        reader: str, kind: str, bad_files: dict[str, Path]) -> None:
    path = bad_files[kind]
    if reader == "convert src=":
        path = path.rename(path.parent / "encoder.pth")
    message = one_line_error(lambda: READERS[reader](path))
    assert str(path) in message and EXPECTED[kind] in message, message


def test_a_checkpoint_of_another_project_is_not_taken_for_a_fusionvo_one(tmp_path: Path) -> None:
    other = tmp_path / "other_project.pth"
    torch.save({"model": {"fc.weight": torch.ones(2, 2)}, "epoch": 7}, other)
    for call in (lambda: load_model_checkpoint(other), lambda: check_run_checkpoint(other, "rgb", resume=False)):
        message = one_line_error(call)
        assert str(other) in message and "not a fusionvo checkpoint" in message and "no fusionvo meta" in message
    message = one_line_error(lambda: load_depth_init(nn.Identity(), other))
    assert message == (f"model.depth_init={str(other)!r} has no 'state_dict' entry: "
                       "not a fusionvo or Lightning checkpoint")
    lightning = tmp_path / "lightning_of_another_project.ckpt"
    torch.save({"state_dict": {"backbone.w": torch.ones(2)}, "epoch": 1, "global_step": 5}, lightning)
    assert "no fusionvo meta" in one_line_error(lambda: load_model_checkpoint(lightning))
    with pytest.raises(ValueError, match=r"holds no 'depth_net\.\*' weights"):
        load_depth_init(nn.Identity(), lightning)


def test_a_checkpoint_of_the_wrong_fusion_or_weights_only_is_refused_where_it_matters(tmp_path: Path) -> None:
    rgb = fusionvo_checkpoint(tmp_path / "rgb.ckpt")
    message = one_line_error(lambda: check_run_checkpoint(rgb, fusion="mlf", resume=True))
    assert message == f"ckpt_path={str(rgb)!r} is a fusion=rgb checkpoint; expected mlf"
    check_run_checkpoint(rgb, fusion="rgb", resume=True)
    best = fusionvo_checkpoint(tmp_path / "best.ckpt", resumable=False)
    check_run_checkpoint(best, fusion="rgb", resume=False)  # train=false: testing weights is fine
    message = one_line_error(lambda: check_run_checkpoint(best, fusion="rgb", resume=True))
    assert str(best) in message and "holds weights only" in message and "cannot serve as a resume point" in message
    assert read_checkpoint(rgb)["global_step"] == 3
    with pytest.raises(FileNotFoundError, match="absent.ckpt: no such checkpoint file"):
        read_checkpoint(tmp_path / "absent.ckpt")


def test_train_refuses_a_broken_ckpt_path_before_building_anything(tmp_path: Path) -> None:
    from conftest import compose_train, tiny_train_overrides
    from fusionvo.train import train

    truncated = tmp_path / "last.ckpt"
    truncated.write_bytes(fusionvo_checkpoint(tmp_path / "good.ckpt").read_bytes()[:1000])
    overrides = [*tiny_train_overrides(tmp_path), "fusion=rgb", f"ckpt_path={truncated}"]
    cfg = compose_train(overrides, run_dir=tmp_path / "run")
    assert "is truncated" in one_line_error(lambda: train(cfg))
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------ atomic writers


def break_text_writes(monkeypatch: pytest.MonkeyPatch, error: BaseException) -> None:
    """Every file the atomic helper opens for writing takes the first half of a write, then ``error``."""
    real_open = builtins.open

    class HalfWriter:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()
            return False

        def write(self, data):
            self.handle.write(data[: len(data) // 2])
            self.handle.flush()
            raise error

        def __getattr__(self, name):
            return getattr(self.handle, name)

    def broken_open(file, mode="r", *args, **kwargs):
        handle = real_open(file, mode, *args, **kwargs)
        return HalfWriter(handle) if "w" in mode else handle

    monkeypatch.setattr(atomic, "open", broken_open, raising=False)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _metrics_json(run_dir: Path) -> None:
    from fusionvo.utils.run_files import write_metrics_json

    write_metrics_json(run_dir, {"status": "ok", "test": {"average": {"t_rel": 1.5}}})


def _config_yaml(run_dir: Path) -> None:
    from omegaconf import OmegaConf

    from fusionvo.utils.run_files import write_resolved_config

    write_resolved_config(run_dir, OmegaConf.create({"seed": 3, "fusion": {"name": "mlf"}}))


def _curve_before_resume(run_dir: Path) -> None:
    from fusionvo.run_record import prepare_resume

    prepare_resume(run_dir, run_dir / "resume.ckpt")  # metrics.csv -> metrics.before_step_3.csv


def _a_curve_to_keep(run_dir: Path) -> None:
    (run_dir / "csv").mkdir(exist_ok=True)
    (run_dir / "csv" / "metrics.csv").write_text("step,train/loss\n0,0.5\n1,0.4\n2,0.3\n3,0.2\n")
    fusionvo_checkpoint(run_dir / "resume.ckpt")


# the file written, the writer, what it needs before each write
TEXT_WRITERS: dict[str, tuple[Callable[[Path], None], Callable[[Path], None]]] = {
    "metrics.json": (_metrics_json, lambda run_dir: None),
    "config.yaml": (_config_yaml, lambda run_dir: None),
    "csv/metrics.before_step_3.csv": (_curve_before_resume, _a_curve_to_keep),
}


@pytest.mark.parametrize("written", TEXT_WRITERS)
@pytest.mark.parametrize("fault", ["kill", "disk full"])
def test_a_text_writer_stopped_mid_write_leaves_the_previous_file_whole(
        written: str, fault: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write, prepare = TEXT_WRITERS[written]
    prepare(tmp_path)
    write(tmp_path)
    prepare(tmp_path)
    before = snapshot(tmp_path)
    assert written in before
    error = Killed() if fault == "kill" else OSError(errno.ENOSPC, "No space left on device")
    break_text_writes(monkeypatch, error)
    with pytest.raises(Killed if fault == "kill" else WriteError) as caught:
        write(tmp_path)
    if fault == "disk full":
        assert str(caught.value) == (f"{tmp_path / written}: could not be written (No space left on device); "
                                     "the previous file, if any, is unchanged")
    assert snapshot(tmp_path) == before  # the previous file whole, nothing beside it


@pytest.mark.parametrize("fault", ["kill", "disk full"])
def test_a_model_checkpoint_stopped_mid_write_leaves_the_previous_one_whole(
        fault: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``save_model_checkpoint``: ``convert``'s output, the portable checkpoint."""
    from fusionvo.checkpoint import save_model_checkpoint

    depth_net, pose_net = nn.Linear(64, 64), nn.Linear(2, 2)
    out = save_model_checkpoint(tmp_path / "model.ckpt", depth_net, pose_net, META)
    before = snapshot(tmp_path)
    break_text_writes(monkeypatch, Killed() if fault == "kill" else OSError(errno.ENOSPC, "No space left on device"))
    with pytest.raises(Killed if fault == "kill" else WriteError) as caught:
        save_model_checkpoint(out, depth_net, pose_net, META)
    if fault == "disk full":
        assert str(caught.value).startswith(f"{out}: could not be written (No space left on device)")
    assert snapshot(tmp_path) == before
    assert read_checkpoint(out)["fusionvo"]["pose_net"]["name"] == "rgb"


def test_a_synthetic_set_regenerated_and_stopped_mid_write_leaves_the_previous_set_whole(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fusionvo.data.synthetic import SyntheticConfig, generate_dataset

    small = {"height": 32, "width": 64, "num_train": 1, "num_val": 0, "num_test": 0, "frames": (2, 2),
             "supersample": 1, "hard_cases": False, "workers": 1}
    out = generate_dataset(SyntheticConfig(seed=0, **small), tmp_path / "synthetic", progress=False)
    before = snapshot(tmp_path)
    break_text_writes(monkeypatch, Killed())
    with pytest.raises(Killed):
        generate_dataset(SyntheticConfig(seed=1, **small), out, progress=False)
    assert snapshot(tmp_path) == before  # the previous set, and no partial folder beside it


# ------------------------------------------------------------------------ Lightning checkpoints


class Toy(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.layer = nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        loss = self.layer(batch[0]).pow(2).mean()
        self.log("toy_loss", loss)
        return loss

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def toy_fit(folder: Path, max_steps: int, ckpt_path: Path | None = None,
            fault: Callable[[pl.Trainer], None] | None = None) -> pl.Trainer:
    torch.manual_seed(0)
    callbacks = [AtomicModelCheckpoint(dirpath=str(folder), filename="best", monitor="toy_loss", save_top_k=1,
                                       every_n_train_steps=1, enable_version_counter=False, save_weights_only=True),
                 LastCheckpoint(dirpath=str(folder), every_n_train_steps=1)]
    trainer = pl.Trainer(max_steps=max_steps, callbacks=callbacks, logger=False, enable_progress_bar=False,
                         enable_model_summary=False, accelerator="cpu", default_root_dir=folder.parent)
    if fault is not None:
        fault(trainer)
    trainer.fit(Toy(), DataLoader(TensorDataset(torch.randn(16, 2)), batch_size=2), ckpt_path=ckpt_path)
    return trainer


def test_the_previous_last_checkpoint_is_kept_and_best_is_written_in_its_own_folder(tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    toy_fit(folder, max_steps=2)
    assert sorted(p.name for p in folder.iterdir()) == ["best.ckpt", "last.ckpt", "last.prev.ckpt"]
    assert read_checkpoint(folder / "last.ckpt", expect="state_dict", resume=True)["global_step"] == 2
    assert read_checkpoint(folder / "last.prev.ckpt", expect="state_dict", resume=True)["global_step"] == 1
    assert "optimizer_states" not in read_checkpoint(folder / "best.ckpt", expect="state_dict")
    state = read_checkpoint(folder / "last.ckpt", expect="state_dict", resume=True)["callbacks"]
    assert any(key.startswith("ModelCheckpoint{") for key in state)  # best's state under Lightning's own key


@pytest.mark.parametrize("which", ["best", "last"])
@pytest.mark.parametrize("fault", ["kill", "disk full"])
def test_a_lightning_checkpoint_stopped_mid_write_leaves_the_previous_files_whole(
        which: str, fault: str, tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    toy_fit(folder, max_steps=2)
    before = snapshot(folder)
    error = Killed() if fault == "kill" else OSError(errno.ENOSPC, "No space left on device")

    def break_saves(trainer: pl.Trainer) -> None:
        io = trainer.strategy.checkpoint_io
        real = io.save_checkpoint

        def half_save(checkpoint, path, storage_options=None):
            real(checkpoint, path, storage_options)
            if Path(path).name.startswith(f".{which}.ckpt."):
                Path(path).write_bytes(Path(path).read_bytes()[:1000])
                raise error

        io.save_checkpoint = half_save

    with pytest.raises(Killed if fault == "kill" else WriteError) as caught:
        toy_fit(folder, max_steps=3, ckpt_path=folder / "last.ckpt", fault=break_saves)
    if fault == "disk full":
        assert str(caught.value).startswith(f"{folder / which}.ckpt: could not be written (No space left on device)")
    after = snapshot(folder)
    assert sorted(after) == sorted(before)  # no temporary file left
    if which == "last":  # best of step 3 went in before; last.ckpt and the one it replaces are the same
        assert after["last.ckpt"] == before["last.ckpt"] and after["last.prev.ckpt"] == before["last.prev.ckpt"]
    else:
        assert after == before
    for name in after:
        read_checkpoint(folder / name, expect="state_dict")


def test_resume_interrupted_skips_an_unreadable_last_checkpoint_in_one_line(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from conftest import compose_train, tiny_train_overrides
    from fusionvo.run_record import interrupted_checkpoint
    from fusionvo.utils.run_files import write_resolved_config

    cfg = compose_train([*tiny_train_overrides(tmp_path), "fusion=rgb", "resume_interrupted=true"], run_dir=tmp_path)
    write_resolved_config(tmp_path, cfg)
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    last, previous = folder / "last.ckpt", fusionvo_checkpoint(folder / "last.prev.ckpt")
    last.write_bytes(previous.read_bytes()[:1000])
    with caplog.at_level("WARNING", logger="fusionvo.train"):
        assert interrupted_checkpoint(cfg) == previous
    lines = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(lines) == 1 and "\n" not in lines[0], lines
    assert f"{last} is truncated" in lines[0] and f"going on from {previous} instead" in lines[0]
    caplog.clear()
    previous.write_text("not a checkpoint either\n")
    with caplog.at_level("WARNING", logger="fusionvo.train"):
        assert interrupted_checkpoint(cfg) is None
    lines = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(lines) == 1 and lines[0].endswith("starting afresh") and str(previous) in lines[0], lines
    fusionvo_checkpoint(last, resumable=False)  # a weights-only file is no resume point either
    assert interrupted_checkpoint(cfg) is None
