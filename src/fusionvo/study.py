"""The study's shared depth start: train ``experiment=depth_pretrain`` once, cache its checkpoint.

Every variant of a study then starts its depth net from that checkpoint (``model.depth_init=...``).
Like the synthetic dataset, the cache is keyed by a fingerprint, here of the composed pretraining
config (data, nets, loss, optimiser, trainer, seed) and of the data it trains on; a change of either
makes a new one. Layout::

    <cache_root>/<fingerprint>/depth_start.ckpt   the checkpoint (written before depth_start.json)
    <cache_root>/<fingerprint>/depth_start.json   fingerprint, config, test depth/odometry, wall time
    <cache_root>/<fingerprint>/run/               the pretraining run directory

An interrupted pretraining (no ``depth_start.json`` yet) goes on from its ``run/checkpoints/last.ckpt``
(``resume_interrupted=true``); without one it starts again.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from fusionvo.utils import hardware  # noqa: F401 - registers ${precision_auto:}, which the fingerprint resolves
from fusionvo.utils.cli import CONF_DIR
from fusionvo.utils.provenance import RESULT_NEUTRAL_KEYS, drop_keys

PRETRAIN_EXPERIMENT = "depth_pretrain"
CHECKPOINT_NAME = "depth_start.ckpt"
RECORD_NAME = "depth_start.json"
# what decides the pretrained weights (logging, paths and dashboards do not)
FINGERPRINT_SECTIONS = ("data", "fusion", "model", "trainer", "seed")


def compose_pretrain_config(overrides: Sequence[str] = (), root_dir: str | Path | None = None) -> DictConfig:
    """``conf/train.yaml`` with ``experiment=depth_pretrain`` and ``overrides``, resolved enough to fingerprint."""
    from hydra import compose, initialize_config_dir

    root = Path(root_dir) if root_dir is not None else Path.cwd()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={PRETRAIN_EXPERIMENT}", f"paths.root_dir={root}",
                                          "paths.output_dir=.", *overrides])
    return cfg


def _data_identity(cfg: DictConfig) -> Any:
    """What identifies the training data: the synthetic generator's fingerprint, else the root path."""
    synthetic = cfg.data.get("synthetic")
    if synthetic is not None:
        from fusionvo.data.synthetic import SyntheticConfig, dataset_fingerprint

        fields = OmegaConf.to_container(synthetic, resolve=True)
        return {"synthetic": dataset_fingerprint(SyntheticConfig(**fields))}
    return {"root": str(cfg.data.root)}


def depth_start_fingerprint(cfg: DictConfig) -> str:
    """A stable hash of what decides the pretrained weights (``FINGERPRINT_SECTIONS`` and the data)."""
    content = {key: OmegaConf.to_container(cfg[key], resolve=True) if isinstance(cfg[key], DictConfig) else cfg[key]
               for key in FINGERPRINT_SECTIONS}
    content["data"].pop("root", None)  # the data's identity below, not where it lies
    content["data"].pop("num_workers", None)
    drop_keys(content, RESULT_NEUTRAL_KEYS)  # how the run is shown or how fast, not what it learns
    content["data_identity"] = _data_identity(cfg)
    payload = json.dumps(content, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def cached_depth_start(cache_root: str | Path, fingerprint: str) -> Path | None:
    """The cached checkpoint of ``fingerprint``, or None when it is absent or incomplete."""
    folder = Path(cache_root) / fingerprint
    record = folder / RECORD_NAME
    ckpt = folder / CHECKPOINT_NAME
    if not (record.is_file() and ckpt.is_file()):
        return None
    try:
        recorded = json.loads(record.read_text()).get("fingerprint")
    except json.JSONDecodeError:
        return None
    return ckpt if recorded == fingerprint else None


def depth_weights_digest(ckpt: str | Path) -> str:
    """SHA-256 of a checkpoint's depth-net tensors (names and bytes, in name order): what a depth start
    hands every job (``model.depth_init`` loads only those)."""
    import torch

    state = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    digest = hashlib.sha256()
    for name in sorted(k for k in state if k.startswith("depth_net.")):
        digest.update(name.encode())
        digest.update(state[name].detach().contiguous().cpu().numpy().tobytes())
    return digest.hexdigest()


def named_by_weights(ckpt: Path, digest: str) -> Path:
    """``depth_start_<digest[:12]>.ckpt`` next to ``ckpt`` (a hard link, else a copy): the path every job
    gets, so that its config hash tells starts with other weights apart. The same config retrained
    elsewhere need not give the same weights; a job of another start is then trained again."""
    named = ckpt.with_name(f"{ckpt.stem}_{digest[:12]}{ckpt.suffix}")
    if not named.is_file():
        tmp = named.with_suffix(".tmp")
        tmp.unlink(missing_ok=True)
        try:
            tmp.hardlink_to(ckpt)
        except OSError:
            shutil.copy2(ckpt, tmp)
        tmp.replace(named)
    return named


def run_pretrain(overrides: Sequence[str], run_dir: Path) -> dict[str, Any]:
    """``python -m fusionvo.train experiment=depth_pretrain OVERRIDES`` into ``run_dir``; its metrics.json."""
    command = [sys.executable, "-m", "fusionvo.train", f"experiment={PRETRAIN_EXPERIMENT}",
               f"hydra.run.dir={run_dir}", "resume_interrupted=true", *overrides]
    print(f"[depth start] training: {' '.join(command)}", flush=True)
    done = subprocess.run(command)
    metrics_path = run_dir / "metrics.json"
    if not metrics_path.is_file():
        raise RuntimeError(f"depth pretraining exited with {done.returncode} and wrote no {metrics_path}")
    metrics = json.loads(metrics_path.read_text())
    if metrics.get("status") != "ok" or not metrics.get("checkpoint"):
        raise RuntimeError(f"depth pretraining failed: {metrics.get('error') or 'no checkpoint'} ({metrics_path})")
    return metrics


def ensure_depth_start(
    overrides: Sequence[str] = (),
    cache_root: str | Path | None = None,
    root_dir: str | Path | None = None,
    train: Callable[[Sequence[str], Path], dict[str, Any]] = run_pretrain,
) -> tuple[Path, dict[str, Any]]:
    """The shared depth start for these overrides: the cached checkpoint, or a new one trained now.

    Args:
        overrides: Hydra overrides of the pretraining (those of the study that change data or nets).
        cache_root: default ``<data_dir>/depth_start``.
        root_dir: ``paths.root_dir`` (default: the current directory).
        train: ``(overrides, run_dir) -> metrics.json payload`` (default :func:`run_pretrain`).

    Returns:
        ``(checkpoint path named by its depth weights, depth_start.json record)``.
    """
    cfg = compose_pretrain_config(overrides, root_dir)
    fingerprint = depth_start_fingerprint(cfg)
    cache = Path(cache_root) if cache_root is not None else Path(str(cfg.paths.data_dir)) / "depth_start"
    found = cached_depth_start(cache, fingerprint)
    folder = cache / fingerprint
    if found is not None:
        record = json.loads((folder / RECORD_NAME).read_text())
        digest = depth_weights_digest(found)
        return named_by_weights(found, digest), {**record, "depth_weights_sha256": digest, "reused": True}
    run_dir = folder / "run"
    if run_dir.exists() and not (run_dir / "checkpoints" / "last.ckpt").is_file():
        shutil.rmtree(run_dir)  # an interrupted earlier attempt with nothing to go on from
    started = time.perf_counter()
    metrics = train(list(overrides), run_dir)
    ckpt = folder / CHECKPOINT_NAME
    tmp = ckpt.with_suffix(".ckpt.tmp")
    shutil.copy2(metrics["checkpoint"], tmp)
    tmp.replace(ckpt)
    record = {
        "fingerprint": fingerprint,
        "checkpoint": str(ckpt),
        "overrides": list(overrides),
        "wall_seconds": time.perf_counter() - started,
        "train_seconds": metrics.get("train_seconds"),
        "resumed_from_step": metrics.get("resumed_from_step"),
        "test_depth": metrics.get("test_depth"),
        "test_average": (metrics.get("test") or {}).get("average"),
        "baseline_straight_average": (metrics.get("baseline_straight") or {}).get("average"),
        "config": {key: OmegaConf.to_container(cfg[key], resolve=True) if isinstance(cfg[key], DictConfig) else cfg[key]
                   for key in FINGERPRINT_SECTIONS},
    }
    (folder / RECORD_NAME).write_text(json.dumps(record, indent=2, default=str) + "\n")  # last: marks it complete
    digest = depth_weights_digest(ckpt)
    return named_by_weights(ckpt, digest), {**record, "depth_weights_sha256": digest, "reused": False}
