"""Shared fixtures: a tiny synthetic KITTI-layout dataset (generated once per session), composed
training configs, and the command line of tiny ``python -m fusionvo.train`` runs.

Other test files can use ``tiny_dataset`` (root of 3 train / 1 val / 1 test sequences of 8 frames
at 64x192), ``tiny_train_overrides(root)`` and ``tiny_multirun`` (a finished 4-job multirun
``fusion=rgb,mlf`` × ``debug_nan_steps=[],[0]``: for each fusion one job that trains and one that
fails on a forced NaN; run once per session).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CONF_DIR = REPO / "conf"
# Reference data the tests read (KITTI poses, published trajectories, paper tables): see data/README.md.
DATA = Path(__file__).resolve().parent / "data"

# Loggers and libraries that would reach the network or pollute $HOME stay local and quiet.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("WANDB_DIR", "/tmp")
os.environ.setdefault("HYDRA_FULL_ERROR", "0")

TINY_SIZE = (64, 192)

# ``make test`` runs the suite on pytest-xdist workers (one per core): each worker, and every run it
# starts, keeps to its share of the cores instead of all of them.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    os.environ.setdefault(
        "OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))))


# The fast lane (``make test-fast``: ``-m "not slow"``) leaves out every test marked slow here: whole
# modules that train or spawn training runs, tests on the training fixtures, tests that start a subprocess,
# the non-mlf cases of tests parametrized over the pose nets (their mlf case stays in) and SLOW_TESTS.
SLOW_MODULES = frozenset({
    "test_compile", "test_dashboards", "test_ema", "test_gpu_check", "test_odometry", "test_packaging",
    "test_study_resume", "test_study_validity", "test_train",
})
# Unit tests that take 5-40 s each on 2 busy cores (several nets at once, bf16 on AVX2, a real fit).
SLOW_TESTS = frozenset({
    "test_convert.py::test_checkpoint_round_trip_and_lightning_layout",
    "test_data.py::test_fit_validate_and_resume_mid_epoch",
    "test_hardware.py::test_the_config_hash_covers_every_option_but_the_declared_neutral_ones",
    "test_models.py::test_antisymmetric_pose_negates_when_the_frames_swap",
    "test_models.py::test_depth_net_bf16_matches_fp32",
    "test_models.py::test_frozen_copy_gives_the_plain_nets_output",
    "test_models.py::test_frozen_depth_net_and_two_stream_trunk_match_the_plain_ones",
    "test_models.py::test_late_fusion_mixes_the_two_streams_by_softmax_alpha",
    "test_models.py::test_output_scale_and_rotation_are_exposed",
    "test_models.py::test_per_image_normalisation_gives_a_darkened_image_the_same_depth",
    "test_models.py::test_per_pair_normalisation_gives_a_darkened_pair_the_same_pose",
    "test_models.py::test_temporal_order_swaps_the_pair_and_inverts_the_prediction",
})
SLOW_FIXTURES = frozenset({"tiny_dataset", "tiny_multirun"})
SUBPROCESS_CALLS = ("subprocess.", "run_train_cli(")
FAST_POSE_NET = "mlf"
COLLECTED_IDS = pytest.StashKey[list]()  # every collected node id, before -k / -m deselect


def _starts_a_subprocess(item: pytest.Item) -> bool:
    """Whether the test's body, or a function of its module it calls by name, starts a subprocess."""
    import inspect

    function = getattr(item, "function", None)
    if function is None:
        return False
    try:
        sources = [inspect.getsource(function)]
    except (OSError, TypeError):
        return False
    module = inspect.getmodule(function)
    for name in function.__code__.co_names:
        helper = getattr(module, name, None)
        if inspect.isfunction(helper) and helper.__module__ == function.__module__:
            try:
                sources.append(inspect.getsource(helper))
            except (OSError, TypeError):
                pass
    return any(call in source for source in sources for call in SUBPROCESS_CALLS)


def _is_slow(item: pytest.Item, pose_nets: frozenset[str]) -> bool:
    if item.get_closest_marker("slow") or item.path.stem in SLOW_MODULES:
        return True
    if f"{item.path.name}::{getattr(item, 'originalname', item.name)}" in SLOW_TESTS:
        return True
    if SLOW_FIXTURES.intersection(getattr(item, "fixturenames", ())):
        return True
    params = getattr(getattr(item, "callspec", None), "params", {})
    if any(isinstance(v, str) and v in pose_nets and v != FAST_POSE_NET for v in params.values()):
        return True
    return _starts_a_subprocess(item)


@pytest.hookimpl(tryfirst=True)  # before -m "not slow" deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    from fusionvo.models import POSE_NETS

    config.stash[COLLECTED_IDS] = [item.nodeid for item in items]
    pose_nets = frozenset(POSE_NETS)
    for item in items:
        if _is_slow(item, pose_nets):
            item.add_marker(pytest.mark.slow)
        group = _shared_fixture_group(item)
        if group:
            item.add_marker(pytest.mark.xdist_group(group))


def _shared_fixture_group(item: pytest.Item) -> str | None:
    """Which costly fixtures ``item`` shares with other tests: ``tiny_multirun``, else its module's own
    module-scoped ones (named by the module). Under pytest-xdist (``--dist loadgroup``) the tests of one
    group run on one worker, which builds each fixture once."""
    info = getattr(item, "_fixtureinfo", None)
    names = info.name2fixturedefs if info is not None else {}
    if "tiny_multirun" in names:
        return "tiny_multirun"
    module = getattr(getattr(item, "module", None), "__name__", None)
    if any(defs[-1].scope == "module" and defs[-1].func.__module__ == module for defs in names.values()):
        return item.path.stem
    return None


def load_experiment_script(name: str):
    """``experiments/<name>.py`` imported as a module (the scripts are not part of the package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def tiny_dataset_config():
    """The generator settings of the session dataset (tiny, no hard cases, 1x supersampling)."""
    from fusionvo.data.synthetic import SyntheticConfig

    return SyntheticConfig(
        height=TINY_SIZE[0], width=TINY_SIZE[1], num_train=3, num_val=1, num_test=1, frames=(8, 8),
        seed=0, supersample=1, hard_cases=False, workers=1,
    )


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Root of a tiny generated dataset: sequences 00-02 train, 03 val, 04 test, 8 frames each."""
    from fusionvo.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("tiny_synthetic")
    return Path(generate_dataset(tiny_dataset_config(), root, progress=False))


def tiny_train_overrides(root: Path, batch_size: int = 2, max_steps: int = 2) -> list[str]:
    """Overrides for a few-second CPU run of ``conf/train.yaml`` on :func:`tiny_dataset`.

    ``max_steps`` optimiser steps with one validation at the end, then the test stage.
    """
    return [
        "data.synthetic=null",
        f"data.root={root}",
        f"data.height={TINY_SIZE[0]}",
        f"data.width={TINY_SIZE[1]}",
        f"data.batch_size={batch_size}",
        "data.eval_batch_size=4",
        "data.num_workers=0",
        "data.cache_images=true",
        "trainer.accelerator=cpu",
        "trainer.precision=32-true",  # what make train runs on every machine
        f"trainer.max_steps={max_steps}",
        "trainer.max_epochs=-1",
        "trainer.check_val_every_n_epoch=null",
        f"trainer.val_check_interval={max_steps}",
        "trainer.log_every_n_steps=1",
        "trainer.enable_model_summary=false",
        "logger.csv.flush_logs_every_n_steps=1",
        "callbacks.progress_bar=null",
        "callbacks.model_summary=null",
        "callbacks.last_checkpoint.every_n_train_steps=2",
        "callbacks.image_panels.every_n_steps=1",
    ]


def compose_train(overrides: Sequence[str], run_dir: Path | None = None):
    """``conf/train.yaml`` composed with ``overrides`` the way ``@hydra.main`` would, for in-process use.

    HydraConfig is set (``${hydra:...}`` resolves); ``paths.output_dir`` is ``run_dir`` when given.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    import fusionvo.utils.cli  # noqa: F401  (registers ${launch_dir:}, as importing any entry point does)
    import fusionvo.utils.dashboards  # noqa: F401  (registers ${study_group:}, as importing fusionvo.train does)

    extra = [f"paths.output_dir={run_dir}"] if run_dir is not None else []
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, *extra], return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg.hydra
    return cfg


def run_train_cli(
    args: Sequence[str], cwd: Path, timeout: float = 300, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    """``python -m fusionvo.train ARGS`` in ``cwd`` (captured output; never raises on failure)."""
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "fusionvo.train", *args], cwd=cwd, env=full_env,
        capture_output=True, text=True, timeout=timeout,
    )


@pytest.fixture(scope="session")
def tiny_multirun(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished multirun folder: jobs 0..3 = (rgb, ok), (rgb, NaN → failed), (mlf, ok), (mlf, failed).

    The failing jobs have their loss forced to NaN at step 0 with ``max_nonfinite_steps=1``, so
    they stop with the guard's error after one step. ``<dir>`` is Hydra's default sweep dir below the
    launch directory (``logs/train/multiruns/<time>/``). Layout: ``<dir>/<job_num>/{metrics.json,
    config.yaml, .hydra/, trajectories/, plots/, checkpoints/best.ckpt, csv/}`` (no last.ckpt).
    """
    base = tmp_path_factory.mktemp("multirun")
    args = [
        "-m",
        *tiny_train_overrides(tiny_dataset),
        "fusion=rgb,mlf",
        "debug_nan_steps=[],[0]",
        "callbacks.nonfinite_guard.max_nonfinite_steps=1",
        "callbacks.last_checkpoint=null",
    ]  # no hydra.sweep.dir: the default layout below the launch directory (conf/hydra/default.yaml)
    env = {key: value for key, value in os.environ.items() if key != "FUSIONVO_ROOT"}
    result = subprocess.run([sys.executable, "-m", "fusionvo.train", *args], cwd=base, capture_output=True,
                            text=True, timeout=600, env={**env, "PYTHONUNBUFFERED": "1"})
    # every job runs; the two failed ones make the sweep exit 1 with one summary line naming them
    summary = [line for line in result.stderr.splitlines() if line.startswith("error: 2 of 4 jobs failed")]
    sweeps = sorted((base / "logs" / "train" / "multiruns").glob("*"))
    if result.returncode != 1 or len(summary) != 1 or len(sweeps) != 1:
        raise AssertionError(f"multirun ended {result.returncode} with sweeps {sweeps}:\n{result.stdout[-3000:]}\n"
                             f"{result.stderr[-3000:]}")
    return sweeps[0]
