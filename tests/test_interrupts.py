"""A run stopped by Ctrl-C or SIGTERM, or killed while writing last.ckpt, goes on with the same weights.

The stop itself (:func:`fusionvo.callbacks.stop_on_signal`) on a toy Lightning module; then tiny real
fits of ``fusionvo.train`` (rgb at 64x64, 3 steps, last.ckpt after each) against one unbroken run: a
resume whose last.ckpt is truncated goes on from last.prev.ckpt, and one real training process stopped
by SIGTERM (sent to its process group, as ``timeout`` does) prints one line, exits with 143 and leaves a
last.ckpt that resumes.
"""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

from conftest import compose_train, tiny_train_overrides
from fusionvo.callbacks import LastCheckpoint, TrainingInterrupted, stop_on_signal
from fusionvo.checkpoint import read_checkpoint

pytestmark = pytest.mark.filterwarnings("ignore:.*(treespec|dataloader is not resumable|exists and is not empty)")


class Counter(pl.Callback):
    """A callback the module brings (as the system brings its weight average): it counts batch ends."""

    def __init__(self) -> None:
        self.batches = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.batches += 1

    def state_dict(self) -> dict[str, int]:
        return {"batches": self.batches}

    def load_state_dict(self, state_dict: dict[str, int]) -> None:
        self.batches = state_dict["batches"]


class Toy(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.layer = nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        return self.layer(batch[0]).pow(2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def configure_callbacks(self):
        return [Counter()]

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        if self.trainer.current_epoch == 0 and batch_idx == getattr(self, "sigterm_after_batch", None):
            os.kill(os.getpid(), signal.SIGTERM)  # after every callback's batch end: Lightning's loop sees it


class SendAt(pl.Callback):
    """Sends this process ``signum`` at the start of the given training batch (or of the fit: -1)."""

    def __init__(self, batch: int, signum: int = signal.SIGINT, times: int = 1) -> None:
        self.batch, self.signum, self.times = batch, signum, times

    def _send(self) -> None:
        for _ in range(self.times):
            os.kill(os.getpid(), self.signum)

    def on_fit_start(self, trainer, pl_module) -> None:
        if self.batch < 0:
            self._send()

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if batch_idx == self.batch and trainer.current_epoch == 0:
            self._send()


def toy_fit(folder: Path, *callbacks: pl.Callback, ckpt_path: Path | None = None,
            sigterm_after_batch: int | None = None) -> Toy:
    """8 steps of 5 batches an epoch, last.ckpt every 3 steps."""
    trainer = pl.Trainer(max_steps=8, callbacks=[*callbacks, LastCheckpoint(str(folder), every_n_train_steps=3)],
                         logger=False, enable_progress_bar=False, enable_model_summary=False, accelerator="cpu",
                         default_root_dir=folder)
    toy = Toy()
    toy.sigterm_after_batch = sigterm_after_batch
    data = DataLoader(TensorDataset(torch.linspace(-1, 1, 20).reshape(10, 2)), batch_size=2)
    with stop_on_signal(trainer):
        trainer.fit(toy, data, ckpt_path=ckpt_path)
    return toy


def toy_stop(folder: Path, sender: SendAt | None = None, sigterm_after_batch: int | None = None) -> TrainingInterrupted:
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(TrainingInterrupted) as caught:
        toy_fit(folder, *([sender] if sender else []), sigterm_after_batch=sigterm_after_batch)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers  # put back
    assert isinstance(caught.value, SystemExit) and not isinstance(caught.value, Exception)
    assert caught.value.code == caught.value.exit_code and "\n" not in str(caught.value)
    return caught.value


def test_ctrl_c_stops_at_the_end_of_the_batch_with_a_last_checkpoint_that_resumes_exactly(tmp_path: Path) -> None:
    stop = toy_stop(tmp_path / "stopped", SendAt(batch=4))
    last = tmp_path / "stopped" / "last.ckpt"
    assert (stop.exit_code, stop.signal_name, stop.step, stop.checkpoint) == (130, "SIGINT", 5, last)
    assert str(stop) == (f"training stopped by SIGINT at step 5; last.ckpt (step 5) is {last}: resume with "
                         f"python -m fusionvo.train <the same overrides> ckpt_path={last}, or rerun the same command "
                         "with resume_interrupted=true")
    saved = read_checkpoint(last, expect="state_dict", resume=True)
    assert saved["global_step"] == 5  # written at the stop, not the periodic save of step 3
    assert read_checkpoint(last.with_name("last.prev.ckpt"), expect="state_dict", resume=True)["global_step"] == 3
    assert saved["callbacks"]["Counter"] == {"batches": 5}  # saved after every other callback's batch end
    resumed = toy_fit(tmp_path / "resumed", ckpt_path=last)
    assert last.is_file() and (tmp_path / "resumed" / "last.ckpt").is_file()  # a resume elsewhere keeps its start
    unbroken = toy_fit(tmp_path / "unbroken")
    for key, value in unbroken.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key


def test_a_second_ctrl_c_stops_at_once_and_the_last_save_is_the_resume_point(tmp_path: Path) -> None:
    stop = toy_stop(tmp_path, SendAt(batch=4, times=2))
    assert (stop.exit_code, stop.step) == (130, 4) and f"last.ckpt (step 3) is {tmp_path / 'last.ckpt'}" in str(stop)


def test_sigterm_just_after_a_batch_end_stops_at_the_next_one_with_its_save(tmp_path: Path) -> None:
    """Lightning's loop would stop between the batch end of step 4 and step 5, with nothing saved there."""
    stop = toy_stop(tmp_path, sigterm_after_batch=3)
    assert (stop.exit_code, stop.signal_name, stop.step) == (143, "SIGTERM", 5)
    assert read_checkpoint(tmp_path / "last.ckpt", expect="state_dict", resume=True)["global_step"] == 5


def test_sigterm_before_the_first_batch_stops_at_once_and_says_a_rerun_starts_afresh(tmp_path: Path) -> None:
    stop = toy_stop(tmp_path, SendAt(batch=-1, signum=signal.SIGTERM))
    assert (stop.exit_code, stop.signal_name, stop.step, stop.checkpoint) == (143, "SIGTERM", 0, None)
    assert "no last.ckpt was written" in str(stop) and "a rerun starts afresh" in str(stop)


# --------------------------------------------------------------------------- real training runs


def run_overrides(root: Path) -> list[str]:
    # 3 batches of one 64x64 snippet per epoch, 3 steps, last.ckpt after each (steps 1 and 2 are mid-epoch)
    return [*tiny_train_overrides(root, batch_size=1, max_steps=3), "data.width=64", "fusion=rgb",
            "trainer.precision=32-true", "trainer.limit_train_batches=3", "trainer.limit_val_batches=0", "test=false",
            "callbacks.image_panels=null", "callbacks.last_checkpoint.every_n_train_steps=1", "resume_interrupted=true"]


def logged_steps(run_dir: Path) -> set[int]:
    """The steps whose training loss the CSV logger has written so far (a row being written is left out)."""
    path = run_dir / "csv" / "metrics.csv"
    text = path.read_text() if path.exists() else ""
    rows = csv.DictReader(text[: text.rfind("\n") + 1].splitlines())
    return {int(row["step"]) for row in rows if row.get("train/loss")}


@pytest.fixture(scope="module")
def unbroken(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run directory of an uninterrupted fit (in this process)."""
    from fusionvo.train import train

    run_dir = tmp_path_factory.mktemp("unbroken")
    train(compose_train(run_overrides(tiny_dataset), run_dir=run_dir))
    return run_dir


def assert_same_training_state(ckpt: Path, reference: Path) -> None:
    got, want = (read_checkpoint(p, expect="state_dict", resume=True) for p in (ckpt, reference))
    assert got["global_step"] == want["global_step"] == 3
    assert got["state_dict"].keys() == want["state_dict"].keys()
    for key, value in want["state_dict"].items():
        assert torch.equal(value, got["state_dict"][key]), key
    for a, b in zip(want["optimizer_states"][0]["state"].values(), got["optimizer_states"][0]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])


def test_a_truncated_last_checkpoint_resumes_from_the_previous_one_with_the_same_weights(
        unbroken: Path, tiny_dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from fusionvo.run_record import interrupted_checkpoint
    from fusionvo.train import train

    run_dir = tmp_path / "killed_while_saving"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.yaml").write_bytes((unbroken / "config.yaml").read_bytes())
    previous = run_dir / "checkpoints" / "last.prev.ckpt"
    os.link(unbroken / "checkpoints" / "last.prev.ckpt", previous)  # never written in place: a link is safe
    last = run_dir / "checkpoints" / "last.ckpt"
    last.write_bytes((unbroken / "checkpoints" / "last.ckpt").read_bytes()[:1000])
    cfg = compose_train(run_overrides(tiny_dataset), run_dir=run_dir)
    with caplog.at_level("WARNING", logger="fusionvo.train"):
        resume_from = interrupted_checkpoint(cfg)
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert resume_from == previous and len(warnings) == 1 and f"{last} is truncated" in warnings[0], warnings
    record = train(cfg, resume_from=resume_from)
    assert record.resumed_from_step == 2 and record.train_steps == 3
    assert_same_training_state(last, unbroken / "checkpoints" / "last.ckpt")


def test_sigterm_stops_a_training_process_in_one_line_with_exit_code_143_and_a_last_checkpoint_that_resumes(
        unbroken: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    """The one real process: SIGTERM to its process group (as ``timeout`` or a scheduler sends it) once
    step 1 is logged; no periodic save, so last.ckpt is the one of the stop."""
    from fusionvo.train import train

    run_dir = tmp_path / "stopped"
    last = run_dir / "checkpoints" / "last.ckpt"
    out, err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    command = [sys.executable, "-m", "fusionvo.train", *run_overrides(tiny_dataset), "trainer.max_steps=50",
               "callbacks.last_checkpoint.every_n_train_steps=100", f"hydra.run.dir={run_dir}"]
    with out.open("w") as stdout, err.open("w") as stderr:
        proc = subprocess.Popen(command, cwd=tmp_path, stdout=stdout, stderr=stderr, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        deadline = time.monotonic() + 240
        while not logged_steps(run_dir) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be stopped"
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=120)
    stderr_text, stdout_text = err.read_text(), out.read_text()
    assert proc.returncode == 143, stderr_text[-2000:]
    assert "Traceback" not in stderr_text and "Traceback" not in stdout_text
    lines = [line for line in stderr_text.splitlines() if "training stopped by" in line]
    assert len(lines) == 1, stderr_text[-2000:]
    stopped = re.fullmatch(r"training stopped by SIGTERM at step (\d+); last\.ckpt \(step (\d+)\) is (.+): resume with "
                           r"python -m fusionvo\.train <the same overrides> ckpt_path=(.+), or rerun the same command "
                           r"with resume_interrupted=true", lines[0])
    assert stopped is not None and stopped[1] == stopped[2] and stopped[3] == stopped[4] == str(last), lines[0]
    step = int(stopped[1])
    assert step == 2 and read_checkpoint(last, resume=True)["global_step"] == 2  # the batch end after the signal
    assert not (run_dir / "metrics.json").exists()  # no failure record: resume_interrupted goes on from it

    record = train(compose_train([*run_overrides(tiny_dataset), f"ckpt_path={last}"], run_dir=tmp_path / "resumed"))
    assert record.train_steps == 3
    resumed = tmp_path / "resumed" / "checkpoints" / "last.ckpt"
    assert_same_training_state(resumed, unbroken / "checkpoints" / "last.ckpt")
