"""The study's shared start: train the start experiment (``depth_pretrain``) once, cache its checkpoint.

Every row of a study then starts its depth net from that checkpoint (``model.depth_init=...``).
Like the synthetic dataset, the cache is keyed by a fingerprint: the identity
(:func:`fusionvo.utils.provenance.identity`) of the pretraining config's learning sections (data, nets,
loss, optimiser, trainer, seed) and the identity of the data it trains on; a change of either makes a
new one. Layout::

    <cache_root>/<fingerprint>/depth_start.ckpt   the checkpoint (written before depth_start.json)
    <cache_root>/<fingerprint>/depth_start.json   fingerprint, config, test depth/odometry, wall time
    <cache_root>/<fingerprint>/run/               the pretraining run directory

An interrupted pretraining (no ``depth_start.json`` yet) goes on from its ``run/checkpoints/last.ckpt``
(``resume_interrupted=true``); without one it starts again. Both files are written atomically.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from fusionvo.utils.atomic import atomic_path, atomic_write_text
from fusionvo.utils.cli import CONF_DIR
from fusionvo.utils.provenance import digest, identity

PRETRAIN_EXPERIMENT = "depth_pretrain"
CHECKPOINT_NAME = "depth_start.ckpt"
RECORD_NAME = "depth_start.json"
#: What decides the pretrained weights (logging, paths and dashboards do not).
FINGERPRINT_SECTIONS = ("data", "fusion", "model", "trainer", "seed")
#: Of ``data``: where it lies (its identity stands for it) and how fast it loads.
DATA_KEYS_LEFT_OUT = ("root", "num_workers")


def compose_pretrain_config(
    overrides: Sequence[str] = (), root_dir: str | Path | None = None, experiment: str = PRETRAIN_EXPERIMENT,
) -> DictConfig:
    """``conf/train.yaml`` with ``experiment`` and ``overrides``, resolvable without Hydra's runtime
    (``paths.root_dir`` is ``root_dir``, default the current directory)."""
    from hydra import compose, initialize_config_dir

    root = Path(root_dir) if root_dir is not None else Path.cwd()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("train", overrides=[f"experiment={experiment}", f"paths.root_dir={root}",
                                           "paths.output_dir=.", *overrides])


def _data_identity(cfg: DictConfig) -> Any:
    """What identifies the training data: the synthetic generator's fingerprint, else the root path."""
    synthetic = cfg.data.get("synthetic")
    if synthetic is not None:
        from fusionvo.data.synthetic import SyntheticConfig, dataset_fingerprint

        fields = OmegaConf.to_container(synthetic, resolve=True)
        return {"synthetic": dataset_fingerprint(SyntheticConfig(**fields))}
    return {"root": str(cfg.data.root)}


def start_identity(cfg: DictConfig) -> dict[str, Any]:
    """:data:`FINGERPRINT_SECTIONS` of the config's identity, the data's place replaced by its identity."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.pop("logger", None)  # result-neutral, and a dashboard's ${...} may need a resolver of its own
    content = identity(cfg)
    learned = {key: content.get(key) for key in FINGERPRINT_SECTIONS}
    for key in DATA_KEYS_LEFT_OUT:
        (learned["data"] or {}).pop(key, None)
    learned["data_identity"] = _data_identity(cfg)
    return learned


def depth_start_fingerprint(cfg: DictConfig) -> str:
    """The digest of :func:`start_identity`: two pretraining configs with one fingerprint learn the same."""
    return digest(start_identity(cfg))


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
    from fusionvo.checkpoint import read_checkpoint

    state = read_checkpoint(ckpt, expect="state_dict")["state_dict"]
    sha = hashlib.sha256()
    for name in sorted(k for k in state if k.startswith("depth_net.")):
        sha.update(name.encode())
        sha.update(state[name].detach().contiguous().cpu().numpy().tobytes())
    return sha.hexdigest()


def named_by_weights(ckpt: Path, weights_sha: str) -> Path:
    """``depth_start_<sha[:12]>.ckpt`` next to ``ckpt`` (a hard link, else a copy): the path every job
    gets, so that its config hash tells starts with other weights apart. The same config retrained
    elsewhere need not give the same weights; a job of another start is then trained again."""
    named = ckpt.with_name(f"{ckpt.stem}_{weights_sha[:12]}{ckpt.suffix}")
    if not named.is_file():
        with atomic_path(named) as tmp:
            tmp.unlink()
            try:
                tmp.hardlink_to(ckpt)
            except OSError:
                shutil.copy2(ckpt, tmp)
    return named


def run_pretrain(
    overrides: Sequence[str], run_dir: Path, experiment: str = PRETRAIN_EXPERIMENT, cwd: str | Path | None = None,
) -> dict[str, Any]:
    """``python -m fusionvo.train experiment=EXPERIMENT OVERRIDES`` in ``cwd`` into ``run_dir``; its metrics.json."""
    command = [sys.executable, "-m", "fusionvo.train", f"experiment={experiment}",
               f"hydra.run.dir={run_dir}", "resume_interrupted=true", *overrides]
    print(f"[depth start] training: {' '.join(command)}", flush=True)
    done = subprocess.run(command, cwd=cwd)
    metrics_path = run_dir / "metrics.json"
    if not metrics_path.is_file():
        raise RuntimeError(f"depth pretraining exited with {done.returncode} and wrote no {metrics_path}")
    metrics = json.loads(metrics_path.read_text())
    if metrics.get("status") != "ok" or not metrics.get("checkpoint"):
        raise RuntimeError(f"depth pretraining failed: {metrics.get('error') or 'no checkpoint'} ({metrics_path})")
    return metrics


Trainer = Callable[[Sequence[str], Path], dict[str, Any]]


def ensure_depth_start(
    overrides: Sequence[str] = (),
    cache_root: str | Path | None = None,
    root_dir: str | Path | None = None,
    train: Trainer | None = None,
    experiment: str = PRETRAIN_EXPERIMENT,
) -> tuple[Path, dict[str, Any]]:
    """The shared depth start for these overrides: the cached checkpoint, or a new one trained now.

    Args:
        overrides: Hydra overrides of the pretraining (those of the study that change data or nets).
        cache_root: default ``<data_dir>/depth_start``.
        root_dir: ``paths.root_dir`` and where the pretraining runs (default: the current directory).
        train: ``(overrides, run_dir) -> metrics.json payload`` (default :func:`run_pretrain` of
            ``experiment`` in ``root_dir``).
        experiment: the ``conf/experiment/`` option the start trains.

    Returns:
        ``(checkpoint path named by its depth weights, depth_start.json record)``.
    """
    cfg = compose_pretrain_config(overrides, root_dir, experiment)
    fingerprint = depth_start_fingerprint(cfg)
    cache = Path(cache_root) if cache_root is not None else Path(str(cfg.paths.data_dir)) / "depth_start"
    found = cached_depth_start(cache, fingerprint)
    folder = cache / fingerprint
    if found is not None:
        record = json.loads((folder / RECORD_NAME).read_text())
        weights = depth_weights_digest(found)
        return named_by_weights(found, weights), {**record, "depth_weights_sha256": weights, "reused": True}
    run_dir = folder / "run"
    if run_dir.exists() and not (run_dir / "checkpoints" / "last.ckpt").is_file():
        shutil.rmtree(run_dir)  # an interrupted earlier attempt with nothing to go on from
    if train is None:
        train = partial(run_pretrain, experiment=experiment, cwd=root_dir)
    started = time.perf_counter()
    metrics = train(list(overrides), run_dir)
    ckpt = folder / CHECKPOINT_NAME
    with atomic_path(ckpt) as tmp:
        shutil.copy2(metrics["checkpoint"], tmp)
    record = {
        "fingerprint": fingerprint,
        "experiment": experiment,
        "checkpoint": str(ckpt),
        "overrides": list(overrides),
        "wall_seconds": time.perf_counter() - started,
        "train_seconds": metrics.get("train_seconds"),
        "resumed_from_step": metrics.get("resumed_from_step"),
        "code_digest": (metrics.get("provenance") or {}).get("code_digest"),
        "test_depth": metrics.get("test_depth"),
        "test_average": (metrics.get("test") or {}).get("average"),
        "baseline_straight_average": (metrics.get("baseline_straight") or {}).get("average"),
        "config": start_identity(cfg),
    }
    atomic_write_text(folder / RECORD_NAME, json.dumps(record, indent=2, default=str) + "\n")  # last: complete
    weights = depth_weights_digest(ckpt)
    return named_by_weights(ckpt, weights), {**record, "depth_weights_sha256": weights, "reused": False}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fusionvo.study.start OUT ROOT EXPERIMENT [OVERRIDE ...]``: :func:`ensure_depth_start`
    with this code, ``{"checkpoint", "record"}`` written to the JSON file ``OUT`` (how a study runs the
    start of ``study.commit`` with that commit's code)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 3:
        print("error: usage: python -m fusionvo.study.start OUT.json ROOT EXPERIMENT [OVERRIDE ...]", file=sys.stderr)
        return 2
    out, root, experiment, *overrides = args
    ckpt, record = ensure_depth_start(overrides, root_dir=root, experiment=experiment)
    atomic_write_text(out, json.dumps({"checkpoint": str(ckpt), "record": record}, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
