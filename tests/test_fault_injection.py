"""Every bad input is one line: a matrix of bad inputs across every entry point.

Each row runs an entry point's ``main(argv)`` in this process and checks the error policy of
:mod:`fusionvo.utils.cli`: the exit code, no traceback on the console, exactly one ``error:`` line on
stderr, and that the line names the bad file, key or value. The data rows corrupt a tiny hand-written
KITTI-layout folder; the checkpoint rows use one tiny fusionvo checkpoint built once for the module.
Below the matrix: the policy itself (internal errors, ``debug=true``, an interrupt, a multirun's
summary, the traceback in the run's log) and one real subprocess.
"""

from __future__ import annotations

import importlib
import logging
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import tiny_train_overrides

H, W = 64, 192
ENTRY_POINTS = {
    "train": "fusionvo.train",
    "odometry": "fusionvo.odometry",
    "evaluate": "fusionvo.evaluate",
    "report": "fusionvo.report.cli",
    "convert": "fusionvo.convert",
    "synthetic": "fusionvo.data.synthetic.__main__",
    "study": "fusionvo.study.__main__",
}
_TIMES: dict[str, float] = {}


# ------------------------------------------------------------------------------------ bad data


def write_kitti(root: Path, lengths: dict[str, int]) -> Path:
    """A hand-written KITTI-layout set: random-texture PNGs, calib.txt with P0-P3, poses/NN.txt."""
    rng = np.random.default_rng(0)
    for name, count in lengths.items():
        folder = root / "sequences" / name
        (folder / "image_2").mkdir(parents=True)
        p2 = [0.5 * W, 0, 0.5 * W, 0, 0, 0.5 * W, 0.5 * H, 0, 0, 0, 1, 0]
        (folder / "calib.txt").write_text("".join(f"P{i}: " + " ".join(f"{v:.6e}" for v in p2) + "\n" for i in range(4)))
        for i in range(count):
            coarse = rng.integers(0, 256, (H // 8 + 1, W // 8 + 1, 3), dtype=np.uint8)
            cv2.imwrite(str(folder / "image_2" / f"{i:06d}.png"), cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC))
        (root / "poses").mkdir(exist_ok=True)
        rows = [np.hstack([np.eye(3), [[0.0], [0.0], [0.8 * i]]]).ravel() for i in range(count)]
        np.savetxt(root / "poses" / f"{name}.txt", np.array(rows), fmt="%.6e")
    return root


def corrupt_png(root: Path) -> Path:
    """Frame 1 of sequence 00 keeps its PNG header (the layout check passes) but its pixels are garbage."""
    path = root / "sequences" / "00" / "image_2" / "000001.png"
    path.write_bytes(path.read_bytes()[:33] + b"\x00not a png stream" * 40)
    return path


def empty_images(root: Path) -> Path:
    folder = root / "sequences" / "00" / "image_2"
    for png in folder.glob("*.png"):
        png.unlink()
    return folder


def mixed_sizes(root: Path) -> Path:
    path = root / "sequences" / "00" / "image_2" / "000002.png"
    cv2.imwrite(str(path), np.zeros((H // 2, W // 2, 3), np.uint8))
    return path


def nan_pose(root: Path) -> Path:
    path = root / "poses" / "00.txt"
    lines = path.read_text().splitlines()
    lines[1] = " ".join(["nan"] + lines[1].split()[1:])
    path.write_text("\n".join(lines) + "\n")
    return path


def short_poses(root: Path) -> Path:
    path = root / "poses" / "00.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:2]) + "\n")
    return path


def no_p2(root: Path) -> Path:
    path = root / "sequences" / "00" / "calib.txt"
    path.write_text("".join(line + "\n" for line in path.read_text().splitlines() if not line.startswith("P2")))
    return path


@dataclass
class Files:
    """What the rows point at; ``kitti(mutate)`` is a fresh copy of the tiny layout, ``mutate``d."""

    tmp: Path
    pristine: Path
    ckpt: Path
    truncated: Path
    not_ckpt: Path
    bad: Path | None = None  # the file or folder the last kitti(mutate) spoiled

    def kitti(self, mutate: Callable[[Path], Path] | None = None) -> Path:
        root = self.tmp / "kitti"
        if not root.exists():
            shutil.copytree(self.pristine, root)
            self.bad = mutate(root) if mutate is not None else None
        return root


@pytest.fixture(scope="module")
def module_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import torch

    base = tmp_path_factory.mktemp("fault_injection")
    # a checkpoint of fusionvo's layout, small: the rows only need its bytes (no row gets to load its nets)
    ckpt = base / "run" / "checkpoints" / "best.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"state_dict": {"depth_net.encoder.conv1.weight": torch.zeros(64, 3, 7, 7)},
                "fusionvo": {"pose_net": {"name": "rgb"}, "depth_net": {}, "image_size": [H, W]}}, ckpt)
    truncated = base / "truncated.ckpt"
    truncated.write_bytes(ckpt.read_bytes()[:1000])
    not_ckpt = base / "notes.ckpt"
    not_ckpt.write_text("these are my notes, not a checkpoint\n")
    return {"pristine": write_kitti(base / "kitti", {"00": 4, "01": 4, "02": 4}), "ckpt": ckpt,
            "truncated": truncated, "not_ckpt": not_ckpt}


@pytest.fixture
def files(module_files: dict[str, Path], tmp_path: Path) -> Files:
    return Files(tmp=tmp_path, **module_files)


@pytest.fixture(autouse=True)
def restore_logging() -> Iterator[None]:
    """Hydra configures the root logger for each in-process run (a console and a file handler): undo it."""
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    lightning = {name: (logging.getLogger(name).handlers[:], logging.getLogger(name).propagate)
                 for name in ("lightning", "lightning.pytorch", "lightning.fabric")}
    yield
    for handler in root.handlers[:]:
        if handler not in saved[0]:
            root.removeHandler(handler)
            handler.close()
    root.handlers[:] = saved[0]
    root.setLevel(saved[1])
    for name, (handlers, propagate) in lightning.items():
        logging.getLogger(name).handlers[:] = handlers
        logging.getLogger(name).propagate = propagate


# ---------------------------------------------------------------------------------- the matrix


def quick_train(f: Files, *extra: str, mutate: Callable[[Path], Path] | None = None) -> list[str]:
    """A 1-step CPU run (no validation, no test) into ``tmp/run`` on the hand-written KITTI layout
    (``mutate``d): it trains on sequence 00 (4 frames: one batch of 2 snippets)."""
    base = tiny_train_overrides(f.kitti(mutate), max_steps=1)
    return [*base, "data=kitti", "data.train_sequences=[00]", "data.val_sequences=[]", "data.test_sequences=[02]",
            "fusion=rgb", "test=false", "trainer.limit_val_batches=0", "callbacks.last_checkpoint=null",
            "callbacks.image_panels=null", f"hydra.run.dir={f.tmp / 'run'}", *extra]


def odometry(f: Files, *extra: str, mutate: Callable[[Path], Path] | None = None) -> list[str]:
    return [f"ckpt={f.ckpt}", f"data.root={f.kitti(mutate)}", "seqs=[0]", f"out_dir={f.tmp / 'odo'}",
            "progress=false", *extra]


def predictions(f: Files, mutate: Callable[[Path], Path] | None = None) -> Path:
    """A folder of one method's predicted ``00.txt`` (the ground truth itself), ``mutate``d like a root."""
    pred = f.tmp / "pred"
    (pred / "poses").mkdir(parents=True, exist_ok=True)
    shutil.copy(f.pristine / "poses" / "00.txt", pred / "poses" / "00.txt")
    f.bad = mutate(pred) if mutate is not None else None
    return pred / "poses"


def release(f: Files) -> Path:
    """An MLF-VO release folder whose three files are cut short."""
    src = f.tmp / "release"
    src.mkdir()
    for name in ("encoder.pth", "depth.pth", "pose.pth"):
        (src / name).write_bytes(f.ckpt.read_bytes()[:1000])
    return src


@dataclass(frozen=True)
class Case:
    entry: str
    argv: Callable[[Files], list[str]]
    names: Callable[[Files], list[str]]  # what the error line must name
    code: int = 2


CASES: dict[str, Case] = {
    # ------------------------------------------------------------------ train: configuration
    "train-negative-lr": Case("train", lambda f: quick_train(f, "model.optimizer.lr=-1"),
                              lambda f: ["model.optimizer.lr", "-1"]),
    "train-max-steps-abc": Case("train", lambda f: quick_train(f, "trainer.max_steps=abc"),
                                lambda f: ["trainer.max_steps", "abc"]),
    "train-ce-threshold-1.5": Case("train", lambda f: quick_train(f, "fusion=mlf", "fusion.pose_net.threshold=1.5"),
                                   lambda f: ["fusion.pose_net.threshold", "1.5"]),
    "train-unknown-alignment": Case("train", lambda f: quick_train(f, "model.alignment=9dof"),
                                    lambda f: ["model.alignment", "9dof"]),
    "train-unknown-fusion": Case("train", lambda f: quick_train(f, "fusion=rgbd"), lambda f: ["fusion", "rgbd"]),
    "train-unknown-key": Case("train", lambda f: quick_train(f, "trainer.max_stepz=1"),
                              lambda f: ["trainer.max_stepz"]),
    "train-height-not-a-multiple-of-32": Case("train", lambda f: quick_train(f, "data.height=100"),
                                              lambda f: ["data.height=100", "multiple of 32"]),
    "train-kitti-root-missing": Case("train", lambda f: quick_train(f, "data.root=/nonexistent/kitti"),
                                     lambda f: ["data.root", "/nonexistent/kitti", "not a directory"]),
    "train-kitti-without-root": Case("train", lambda f: ["data=kitti", f"hydra.run.dir={f.tmp / 'run'}"],
                                     lambda f: ["data.root"]),
    # ---------------------------------------------------------------------- train: checkpoints
    "train-ckpt-path-missing": Case("train", lambda f: quick_train(f, f"ckpt_path={f.tmp / 'nope.ckpt'}"),
                                    lambda f: ["ckpt_path", str(f.tmp / "nope.ckpt")]),
    "train-ckpt-path-truncated": Case("train", lambda f: quick_train(f, f"ckpt_path={f.truncated}"),
                                      lambda f: [str(f.truncated)]),
    "train-ckpt-path-not-a-checkpoint": Case("train", lambda f: quick_train(f, f"ckpt_path={f.not_ckpt}"),
                                             lambda f: [str(f.not_ckpt)]),
    "train-depth-init-truncated": Case("train", lambda f: quick_train(f, f"model.depth_init={f.truncated}"),
                                       lambda f: [str(f.truncated)]),
    "train-depth-init-not-a-checkpoint": Case("train", lambda f: quick_train(f, f"model.depth_init={f.not_ckpt}"),
                                              lambda f: [str(f.not_ckpt)]),
    # ---------------------------------------------------------------- train: data found mid-run
    "train-corrupt-png-read-while-training": Case(
        "train", lambda f: quick_train(f, "data.cache_images=false", mutate=corrupt_png),
        lambda f: [str(f.bad), "decode"]),
    # ------------------------------------------------------------------------------- odometry
    "odometry-without-data-root": Case("odometry", lambda f: [f"ckpt={f.ckpt}"], lambda f: ["data.root"]),
    "odometry-ckpt-missing": Case("odometry", lambda f: [*odometry(f), f"ckpt={f.tmp / 'nope.ckpt'}"],
                                  lambda f: [str(f.tmp / "nope.ckpt")]),
    "odometry-ckpt-truncated": Case("odometry", lambda f: [*odometry(f), f"ckpt={f.truncated}"],
                                    lambda f: [str(f.truncated)]),
    "odometry-ckpt-not-a-checkpoint": Case("odometry", lambda f: [*odometry(f), f"ckpt={f.not_ckpt}"],
                                           lambda f: [str(f.not_ckpt)]),
    "odometry-unknown-alignment": Case("odometry", lambda f: odometry(f, "alignment=9dof"),
                                       lambda f: ["alignment", "9dof"]),
    "odometry-mixed-image-sizes": Case("odometry", lambda f: odometry(f, mutate=mixed_sizes),
                                      lambda f: [str(f.bad), "one size"]),
    "odometry-empty-image-folder": Case("odometry", lambda f: odometry(f, mutate=empty_images),
                                        lambda f: [str(f.bad), "no frames"]),
    "odometry-pose-file-with-nan": Case("odometry", lambda f: odometry(f, mutate=nan_pose),
                                        lambda f: [str(f.bad), "non-finite"]),
    "odometry-pose-file-too-few-rows": Case("odometry", lambda f: odometry(f, mutate=short_poses),
                                            lambda f: [str(f.bad), "2 poses", "4 frames"]),
    "odometry-calib-without-p2": Case("odometry", lambda f: odometry(f, mutate=no_p2), lambda f: [str(f.bad), "P2"]),
    # ------------------------------------------------------------------------------- evaluate
    "evaluate-pred-dir-missing": Case(
        "evaluate", lambda f: [f"pred_dir={f.tmp / 'nowhere'}", f"gt_dir={f.pristine / 'poses'}"],
        lambda f: [str(f.tmp / "nowhere")]),
    "evaluate-pred-dir-without-pose-files": Case(
        "evaluate", lambda f: [f"pred_dir={f.kitti() / 'sequences'}", f"gt_dir={f.pristine / 'poses'}"],
        lambda f: [str(f.tmp / "kitti" / "sequences"), "09.txt"]),
    "evaluate-prediction-with-nan": Case(
        "evaluate", lambda f: [f"pred_dir={predictions(f, nan_pose)}", f"gt_dir={f.pristine / 'poses'}"],
        lambda f: [str(f.bad), "non-finite"]),
    "evaluate-without-gt-dir": Case("evaluate", lambda f: [f"pred_dir={predictions(f)}"], lambda f: ["gt_dir"]),
    # --------------------------------------------------------------------------------- report
    "report-results-folder-missing": Case("report", lambda f: [str(f.tmp / "nowhere")],
                                          lambda f: [str(f.tmp / "nowhere")]),
    "report-results-folder-is-a-file": Case("report", lambda f: [str(f.not_ckpt)], lambda f: [str(f.not_ckpt)]),
    "report-results-folder-without-runs": Case("report", lambda f: [str(f.kitti())], lambda f: [str(f.tmp / "kitti")]),
    "report-without-folder": Case("report", lambda f: [], lambda f: ["multirun folder"]),
    # -------------------------------------------------------------------------------- convert
    "convert-release-folder-missing": Case(
        "convert", lambda f: ["from=mlfvo", f"src={f.tmp / 'nowhere'}", f"out={f.tmp / 'm.ckpt'}", "variant=early"],
        lambda f: [str(f.tmp / "nowhere")]),
    "convert-unknown-variant": Case(
        "convert", lambda f: ["from=mlfvo", f"src={f.tmp}", f"out={f.tmp / 'm.ckpt'}", "variant=multi"],
        lambda f: ["variant", "multi"]),
    "convert-unknown-option": Case("convert", lambda f: ["from=mlfvo", "colour=1"], lambda f: ["colour"]),
    "convert-truncated-release-file": Case(
        "convert", lambda f: ["from=mlfvo", f"src={release(f)}", f"out={f.tmp / 'm.ckpt'}", "variant=early"],
        lambda f: [str(f.tmp / "release" / "encoder.pth")]),
    # ---------------------------------------------------------------------- synthetic generator
    "synthetic-negative-count": Case("synthetic", lambda f: [f"out={f.tmp / 'set'}", "num_train=-2"],
                                     lambda f: ["num_train", "-2"]),
    "synthetic-height-not-a-number": Case("synthetic", lambda f: [f"out={f.tmp / 'set'}", "height=big"],
                                          lambda f: ["height", "big"]),
    "synthetic-argument-not-key-value": Case("synthetic", lambda f: ["hello"], lambda f: ["hello"]),
    "synthetic-config-file-missing": Case("synthetic", lambda f: [f"out={f.tmp / 'set'}", f"config={f.tmp / 'g.yaml'}"],
                                          lambda f: [str(f.tmp / "g.yaml")]),
    # ---------------------------------------------------------------------------------- study
    "study-unknown-study": Case("study", lambda f: ["study=no_such_study"], lambda f: ["no_such_study"]),
    "study-unknown-key": Case("study", lambda f: ["no_such_key=1"], lambda f: ["no_such_key"]),
    "study-former-flag": Case("study", lambda f: ["--quick"], lambda f: ["--quick", "study=quick"]),
}


def entry_main(entry: str) -> Callable[[list[str]], object]:
    module = importlib.import_module(ENTRY_POINTS[entry])
    main = getattr(module, "main", None)
    if main is None:
        pytest.skip(f"{ENTRY_POINTS[entry]} has no main(argv) yet")
    return main


def call_main(entry: str, argv: list[str], capfd: pytest.CaptureFixture) -> tuple[int, str, str]:
    """``main(argv)`` of an entry point: (exit code, stdout, stderr)."""
    main = entry_main(entry)
    code = 0
    try:
        main(argv)
    except SystemExit as exited:
        code = exited.code if isinstance(exited.code, int) else 1
    out, err = capfd.readouterr()
    return code, out, err


def one_error_line(out: str, err: str) -> str:
    """The one ``error:`` line of stderr (and no traceback anywhere)."""
    assert "Traceback" not in err and "Traceback" not in out, err[-3000:] + out[-3000:]
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, err[-3000:]
    return errors[0]


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_input_is_one_line(name: str, files: Files, capfd: pytest.CaptureFixture) -> None:
    case = CASES[name]
    argv = case.argv(files)
    started = time.perf_counter()
    code, out, err = call_main(case.entry, argv, capfd)
    _TIMES[name] = time.perf_counter() - started
    line = one_error_line(out, err)
    assert code == case.code, f"exit code {code}, expected {case.code}: {line}"
    for expected in case.names(files):
        assert expected in line, f"{expected!r} not in {line!r}"


def test_the_matrix_covers_every_entry_point_and_stays_quick() -> None:
    assert len(CASES) >= 25 and {case.entry for case in CASES.values()} == set(ENTRY_POINTS)
    if len(_TIMES) == len(CASES):  # the whole matrix ran before this test, in this process
        # its budget is 45 s on 2 free cores (the first row pays the imports); twice that on busy ones
        assert sum(_TIMES.values()) < 90, sorted(_TIMES.items(), key=lambda item: -item[1])[:5]


# ---------------------------------------------------------------------------------- the policy


def failing_validation(monkeypatch: pytest.MonkeyPatch, err: BaseException) -> None:
    import fusionvo.train

    def validate(cfg) -> None:
        raise err

    monkeypatch.setattr(fusionvo.train, "validate_config", validate)


def test_a_bug_is_one_internal_error_line_and_the_traceback_is_in_the_run_log(
        files: Files, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture) -> None:
    failing_validation(monkeypatch, RuntimeError("boom"))
    code, out, err = call_main("train", quick_train(files), capfd)
    line = one_error_line(out, err)
    log = files.tmp / "run" / "train.log"
    assert code == 1 and line == f"error: internal error: RuntimeError: boom (full traceback in {log})"
    assert "Traceback (most recent call last)" in log.read_text() and "RuntimeError: boom" in log.read_text()
    assert "job failed" not in out  # the console has the one line only


def test_debug_true_brings_the_traceback_back_to_the_console(
        files: Files, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture) -> None:
    failing_validation(monkeypatch, RuntimeError("boom"))
    code, _, err = call_main("train", quick_train(files, "debug=true"), capfd)
    assert code == 1 and "Traceback (most recent call last)" in err
    assert err.strip().splitlines()[-1].startswith("error: internal error: RuntimeError: boom")


def test_an_interrupt_prints_its_own_line_and_exits_with_its_code(
        files: Files, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture) -> None:
    import fusionvo.callbacks

    message = "training interrupted by SIGTERM at step 0: checkpoints/last.ckpt kept"
    kind = getattr(fusionvo.callbacks, "TrainingInterrupted", None)
    if kind is not None:
        interrupt = kind(message, 143, "SIGTERM", 0, None)
    else:  # the shape of fusionvo.callbacks' own: a one-line message and an exit code
        class TrainingInterrupted(SystemExit):
            exit_code = 143

            def __str__(self) -> str:
                return message

        monkeypatch.setattr(fusionvo.callbacks, "TrainingInterrupted", TrainingInterrupted, raising=False)
        interrupt = TrainingInterrupted(143)
    failing_validation(monkeypatch, interrupt)
    code, out, err = call_main("train", quick_train(files), capfd)
    assert code == 143 and err.strip().splitlines() == [str(interrupt)] and "Traceback" not in out
    assert not (files.tmp / "run" / "metrics.json").exists()  # no failure record: resume_interrupted goes on


def test_a_multirun_records_each_failed_job_goes_on_and_ends_with_one_summary_line(
        files: Files, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture) -> None:
    import fusionvo.train
    from fusionvo.config_checks import ConfigError

    def validate(cfg) -> None:  # job 0: bad input; job 1: a bug
        raise ConfigError("seed=0: a bad value") if cfg.seed == 0 else RuntimeError("boom")

    monkeypatch.setattr(fusionvo.train, "validate_config", validate)
    sweep = files.tmp / "sweep"
    code, out, err = call_main("train", ["-m", "seed=0,1", f"hydra.sweep.dir={sweep}"], capfd)
    line = one_error_line(out, err)
    assert code == 1 and line == f"error: 2 of 2 jobs failed: {sweep / '0'}, {sweep / '1'} " \
                                 "(each one's metrics.json and log file say why)"
    assert "job failed: ConfigError: seed=0: a bad value" in out  # each job's own line, on the console
    assert f"job failed: RuntimeError: boom (traceback in {sweep / '1' / 'train.log'})" in out
    assert "Traceback (most recent call last)" in (sweep / "1" / "train.log").read_text()
    assert all((sweep / job / "metrics.json").is_file() for job in ("0", "1"))


def test_a_real_process_prints_one_line_only(files: Files) -> None:
    """The one subprocess: what a user's terminal gets (stdout and stderr) from a failed run."""
    done = subprocess.run([sys.executable, "-m", "fusionvo.odometry", f"ckpt={files.ckpt}"], cwd=files.tmp,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "HYDRA_FULL_ERROR": "0"})
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        f"error: data.root is required: python -m fusionvo.odometry ckpt={files.ckpt} data.root=<KITTI-layout root> "
        f"(or data.source=<video or image folder>)"]
