"""A saved checkpoint on the held-out drives: test drives that no run trains, validates or is tuned on.

The drives come from ``conf/data/synthetic_generator/heldout.yaml``: two of KITTI 09's and 10's lengths
(1.70 km, 0.92 km) with the hard sections of the default set's test sequences, their own seed, their own
root (``data/synthetic_heldout_<H>x<W>``) and names ``100``, ``101`` that no generated training set (at
most 100 sequences, ``00``-``99``) can have. They are generated on first use and reused while their
``fingerprint.txt`` matches::

    from fusionvo.heldout import evaluate_heldout
    record = evaluate_heldout("RUN/checkpoints/best.ckpt", None, "RUN")  # writes RUN/heldout.json

or ``python -m fusionvo.heldout ckpt=RUN/checkpoints/best.ckpt`` (conf/heldout.yaml).

``heldout.json`` holds the blocks of a run's ``metrics.json`` under the same names, over the held-out
drives: ``test`` (``{"100": {t_rel, r_rel, ate_rmse, rpe_trans, rpe_rot, ..}, .., "average": {..}}``),
``baseline_straight`` (constant straight motion, same layout), ``test_conditions`` and
``baseline_straight_conditions`` (``{seq: {condition: {rpe_trans, rpe_rot, pairs}}, .., "average"}``),
beside ``kind: "heldout"``, the checkpoint, the set's root, fingerprint and generator settings, and each
drive's frames and length. The trajectories go to ``<out_dir>/heldout/`` (:func:`fusionvo.odometry.run_odometry`).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fusionvo.data.synthetic import (
    SyntheticConfig,
    dataset_fingerprint,
    ensure_synthetic_dataset,
    split_names,
)
from fusionvo.data.synthetic.config import config_content
from fusionvo.utils.cli import CONF_DIR

__all__ = [
    "HELDOUT_FILE", "TRAJECTORY_DIR", "check_heldout", "default_out_dir", "default_root", "evaluate_heldout",
    "heldout_generator", "main", "prepare_heldout", "read_heldout_json", "resolve_data_config",
]

log = logging.getLogger(__name__)

HELDOUT_FILE = "heldout.json"
TRAJECTORY_DIR = "heldout"  # below out_dir: run_odometry's trajectories, plots and metrics.json
GENERATOR_CONFIG = CONF_DIR / "data" / "synthetic_generator" / "heldout.yaml"
# Names of a held-out set start here: beyond every name a generated set of at most 100 sequences has.
FIRST_HELDOUT_SEQUENCE = 100


def heldout_generator(**overrides: Any) -> SyntheticConfig:
    """The held-out drives' generator settings (``conf/data/synthetic_generator/heldout.yaml``), with
    ``overrides`` (SyntheticConfig fields, e.g. ``height=192, width=640``) on top."""
    from omegaconf import OmegaConf

    fields = OmegaConf.to_container(OmegaConf.load(GENERATOR_CONFIG), resolve=True)
    return SyntheticConfig(**{**fields, **overrides})


def default_root(cfg: SyntheticConfig, data_dir: str | Path | None = None) -> Path:
    """``<data_dir>/synthetic_heldout_<H>x<W>``; ``data_dir`` defaults to ``$FUSIONVO_ROOT/data``, else
    ``./data`` (where conf/paths/default.yaml puts the datasets)."""
    if data_dir is None:
        data_dir = Path(os.environ.get("FUSIONVO_ROOT", ".")) / "data"
    return Path(data_dir) / f"synthetic_heldout_{cfg.height}x{cfg.width}"


def check_heldout(cfg: SyntheticConfig) -> None:
    """Raise ValueError unless ``cfg`` is a held-out set: test drives only, named from 100 on."""
    if cfg.num_train or cfg.num_val or not cfg.num_test:
        raise ValueError(
            f"held-out set: num_train={cfg.num_train}, num_val={cfg.num_val}, num_test={cfg.num_test}; expected "
            f"test drives only (num_train=0, num_val=0, num_test >= 1)"
        )
    if cfg.first_sequence < FIRST_HELDOUT_SEQUENCE:
        raise ValueError(
            f"held-out set: first_sequence={cfg.first_sequence}; expected >= {FIRST_HELDOUT_SEQUENCE} (names no "
            f"training set can have)"
        )


def resolve_data_config(data_cfg: Any, image_size: tuple[int, int] | None = None) -> tuple[SyntheticConfig, Path]:
    """The held-out generator settings and root of ``data_cfg``.

    ``data_cfg``: a mapping (or DictConfig, e.g. the ``data`` node of conf/heldout.yaml) with
    ``synthetic`` (SyntheticConfig fields, or a SyntheticConfig) and optionally ``root`` (default:
    :func:`default_root`); a SyntheticConfig; or None: :func:`heldout_generator` at ``image_size``.
    """
    if data_cfg is None:
        size = {} if image_size is None else {"height": int(image_size[0]), "width": int(image_size[1])}
        cfg = heldout_generator(**size)
        return cfg, default_root(cfg)
    if isinstance(data_cfg, SyntheticConfig):
        check_heldout(data_cfg)
        return data_cfg, default_root(data_cfg)
    from omegaconf import DictConfig, OmegaConf

    if isinstance(data_cfg, DictConfig):
        data_cfg = OmegaConf.to_container(data_cfg, resolve=True)
    if not isinstance(data_cfg, Mapping) or data_cfg.get("synthetic") is None:
        raise ValueError("held-out data config: expected a mapping with 'synthetic' (the generator settings) "
                         "and optionally 'root'")
    synthetic = data_cfg["synthetic"]
    if not isinstance(synthetic, SyntheticConfig):
        try:
            synthetic = SyntheticConfig(**dict(synthetic))
        except TypeError as err:
            raise ValueError(f"held-out data.synthetic: {err} (valid keys are the SyntheticConfig fields)") from None
    check_heldout(synthetic)
    root = data_cfg.get("root")
    return synthetic, Path(root) if root else default_root(synthetic)


@contextmanager
def _generation_lock(root: Path) -> Iterator[None]:
    """One generation of ``root`` at a time across processes (study jobs that finish together)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: the writer's swap-in still keeps the set whole
        yield
        return
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def prepare_heldout(cfg: SyntheticConfig, root: str | Path, progress: bool = False) -> Path:
    """Generate the held-out set into ``root`` unless ``root/fingerprint.txt`` matches ``cfg``; returns ``root``."""
    check_heldout(cfg)
    root = Path(root).expanduser().absolute()
    with _generation_lock(root):
        return ensure_synthetic_dataset(cfg, root, progress=progress)


def _checkpoint_image_size(ckpt: Path) -> tuple[int, int]:
    from fusionvo.checkpoint import META_KEY, read_checkpoint

    meta = read_checkpoint(ckpt, mmap=True)[META_KEY]
    if "image_size" not in meta:
        raise ValueError(f"{ckpt}: checkpoint meta has no 'image_size' [H, W]")
    height, width = (int(s) for s in meta["image_size"])
    return height, width


def default_out_dir(ckpt: str | Path) -> Path:
    """The run dir ``RUN`` of ``RUN/checkpoints/X.ckpt``, else the checkpoint's folder."""
    ckpt = Path(ckpt)
    return ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent


def evaluate_heldout(
    ckpt: str | Path,
    data_cfg: Any = None,
    out_dir: str | Path | None = None,
    *,
    batch_size: int = 8,
    precision: str = "fp32",
    alignment: str = "7dof",
    threads: int = 2,
    progress: bool = False,
    allow_import: str | list[str] | None = None,
) -> dict[str, Any]:
    """Run ``ckpt`` over every held-out drive; write ``<out_dir>/heldout.json`` (atomically) and return it.

    Args:
        ckpt: a fusionvo or Lightning checkpoint (e.g. ``RUN/checkpoints/best.ckpt``).
        data_cfg: the held-out set (:func:`resolve_data_config`); None: conf's held-out drives rendered at
            the checkpoint's input size, in :func:`default_root`.
        out_dir: where ``heldout.json`` goes (None: :func:`default_out_dir`, the run dir); the
            trajectories go to ``<out_dir>/heldout/``.
        batch_size, precision, alignment, threads, allow_import: as :func:`fusionvo.odometry.run_odometry`.

    Returns:
        The ``heldout.json`` payload (module docstring; NaN, e.g. t_rel of a drive under 100 m, as None).

    Raises:
        FileNotFoundError: no such checkpoint. ValueError: a set that is not a held-out one, bad options.
    """
    from fusionvo.data.kitti import load_sequence
    from fusionvo.metrics import condition_breakdown, kitti_odometry_metrics
    from fusionvo.metrics.conditions import load_frame_conditions
    from fusionvo.metrics.odometry import travelled_distance
    from fusionvo.odometry import run_odometry
    from fusionvo.utils.atomic import atomic_write_text
    from fusionvo.utils.run_files import json_safe, straight_motion_baseline, straight_motion_conditions

    ckpt = Path(ckpt)
    if not ckpt.is_file():
        raise FileNotFoundError(f"ckpt={ckpt}: checkpoint file not found")
    image_size = _checkpoint_image_size(ckpt)
    cfg, root = resolve_data_config(data_cfg, image_size)
    if (cfg.height, cfg.width) != image_size:
        log.warning("held-out drives are %dx%d, the checkpoint's input %dx%d: frames are resized (set "
                    "data.synthetic.height/width to render them at the input size)", cfg.height, cfg.width, *image_size)
    root = prepare_heldout(cfg, root, progress=progress)
    names = split_names(cfg)["test"]
    out = Path(out_dir) if out_dir is not None else default_out_dir(ckpt)
    summary = run_odometry(ckpt, root, names, out_dir=out / TRAJECTORY_DIR, batch_size=batch_size,
                           precision=precision, alignment=alignment, threads=threads, progress=progress,
                           allow_import=allow_import)
    gt, labels, drives = {}, {}, {}
    for name in names:
        sequence = load_sequence(root, name)
        gt[name] = sequence.poses
        labels[name] = load_frame_conditions(sequence.folder / "conditions.json", len(sequence))
        drives[name] = {"frames": len(sequence), "length_m": float(travelled_distance(sequence.poses)[-1])}
    results = {r.seq: kitti_odometry_metrics(r.poses, gt[r.seq], alignment=alignment) for r in summary["results"]}
    record = {
        "kind": "heldout",
        "ckpt": str(ckpt),
        "fusion": summary["meta"]["pose_net"].get("name"),
        "data_root": str(root),
        "fingerprint": dataset_fingerprint(cfg),
        "generator": config_content(cfg),
        "alignment": alignment,
        "precision": precision,
        "drives": drives,
        "test": summary["metrics"],
        "baseline_straight": straight_motion_baseline(gt, alignment=alignment),
        "test_conditions": condition_breakdown(results, labels),
        "baseline_straight_conditions": straight_motion_conditions(gt, labels, alignment=alignment),
        "trajectories": str(out / TRAJECTORY_DIR),
    }
    record = json_safe(record)
    atomic_write_text(out / HELDOUT_FILE, json.dumps(record, indent=2, allow_nan=False) + "\n")
    log.info("held-out drives %s: wrote %s", ", ".join(names), out / HELDOUT_FILE)
    return record


def read_heldout_json(run_dir: str | Path) -> dict[str, Any]:
    """Read ``<run_dir>/heldout.json``."""
    path = Path(run_dir) / HELDOUT_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no heldout.json in this run directory (python -m fusionvo.heldout "
                                f"ckpt={Path(run_dir) / 'checkpoints' / 'best.ckpt'})")
    return json.loads(path.read_text())


# ------------------------------------------------------------------------------------------ the CLI


def print_summary(record: Mapping[str, Any], path: Path) -> None:
    """The held-out metrics beside the straight-motion baseline (rich)."""
    from rich.console import Console
    from rich.table import Table

    def cell(value: Any) -> str:
        return "—" if value is None else f"{value:.3f}"

    columns = (("t_rel", "t_rel (%)"), ("r_rel", "r_rel (deg/100m)"), ("ate_rmse", "ATE (m)"),
               ("rpe_trans", "RPE t (m)"), ("rpe_rot", "RPE r (deg)"))
    table = Table(title=f"held-out drives ({record['fusion']}) → {path}")
    table.add_column("drive")
    table.add_column("km", justify="right")
    for _, title in columns:
        table.add_column(title, justify="right")
    for seq, values in record["test"].items():
        km = f"{record['drives'][seq]['length_m'] / 1000:.2f}" if seq in record["drives"] else ""
        base = record["baseline_straight"].get(seq, {})
        table.add_row(seq, km, *[f"{cell(values.get(k))} ({cell(base.get(k))})" for k, _ in columns])
    console = Console()
    console.print(table)
    console.print("in brackets: constant straight motion on the same drive")


def task(cfg: Any) -> None:
    """The Hydra task function (:func:`fusionvo.utils.cli.run_job`)."""
    from fusionvo.utils.cli import run_job

    run_job(lambda: _run(cfg), debug=cfg.get("debug", False), prog="fusionvo.heldout")


def _run(cfg: Any) -> None:
    import torch

    from fusionvo.utils.cli import require

    ckpt = Path(require(cfg, "ckpt", "python -m fusionvo.heldout ckpt=<run_dir>/checkpoints/best.ckpt"))
    if not ckpt.is_file():
        raise FileNotFoundError(f"ckpt={ckpt}: checkpoint file not found")
    if cfg.size_from_checkpoint:  # the root's name follows the size (an interpolation in conf/data/heldout.yaml)
        cfg.data.synthetic.height, cfg.data.synthetic.width = _checkpoint_image_size(ckpt)
    if cfg.num_threads is not None:
        torch.set_num_threads(int(cfg.num_threads))
    out = Path(cfg.out_dir) if cfg.out_dir is not None else default_out_dir(ckpt)
    record = evaluate_heldout(ckpt, cfg.data, out, batch_size=int(cfg.batch_size), precision=str(cfg.precision),
                              alignment=str(cfg.alignment), progress=bool(cfg.progress),
                              allow_import=cfg.get("allow_import"))
    print_summary(record, out / HELDOUT_FILE)


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.heldout ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a failure
    ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    from fusionvo.utils.cli import run_hydra_app

    run_hydra_app(task, "heldout", argv, prog="fusionvo.heldout")


if __name__ == "__main__":
    main()
