"""What produced a run: the commit, the package versions, the machine; and the config's identity.

Every ``metrics.json`` that fusionvo.train writes carries ``provenance`` (:func:`provenance`) and
``config_hash`` (:func:`config_hash`). The report lists the commits a study spans; a study that is
run again keeps a job whose ``metrics.json`` holds the same ``config_hash`` (``skip_completed``).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
from functools import lru_cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

PACKAGES: tuple[str, ...] = ("torch", "lightning", "hydra-core", "fusionvo")
# keys that say how a run is shown (images, progress, summaries), not what it learns: the config hash
# and the study's depth-start fingerprint both leave them out, so moving or retuning them keeps a study
RESULT_NEUTRAL_KEYS: tuple[str, ...] = (
    "model.log_images_every_n_steps", "model.num_log_images", "model.compile",
    "callbacks.image_panels", "callbacks.run_outputs", "callbacks.progress_bar", "callbacks.model_summary", "callbacks.lr_monitor",
)
# ... plus where or how a run is kept: a resumed study may change them
CONFIG_HASH_IGNORED: tuple[str, ...] = ("paths", "skip_completed", "skip_failed", "resume_interrupted", "logger",
                                         *RESULT_NEUTRAL_KEYS)
# Options added after runs were recorded, left out of the hashes while at their off value: a run that does
# not use one learns what it learned before, so its recorded jobs and the cached depth start stay valid.
INERT_WHEN_OFF: dict[str, Any] = {"model.pose_init": None, "model.depth_net.normalize_input": "fixed"}
_SOURCE = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)
def git_state(where: str | Path = _SOURCE) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout that holds ``where``."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return {"commit": None, "dirty": None}
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=where,
                                capture_output=True, text=True, timeout=10)
        return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}
    except (OSError, subprocess.TimeoutExpired):  # no git on this machine
        return {"commit": None, "dirty": None}


def package_versions() -> dict[str, str | None]:
    """Installed versions of :data:`PACKAGES` (None for one that is not installed)."""
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def hardware() -> dict[str, Any]:
    """The CPU (model, cores) and the GPU (name, count) this process sees."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpus = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if torch.cuda.is_available() else []
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "gpu": gpus[0] if gpus else None, "gpu_count": len(gpus)}


def provenance() -> dict[str, Any]:
    """``{"commit", "dirty", "versions": {package: version}, "hardware": {...}}``."""
    return {**git_state(), "versions": package_versions(), "hardware": hardware()}


def _without_prefix(node: Any, prefix: str, marker: str = "<run_dir>") -> Any:
    """``node`` with every string under ``prefix`` re-rooted at ``marker``."""
    if isinstance(node, dict):
        return {k: _without_prefix(v, prefix, marker) for k, v in node.items()}
    if isinstance(node, list):
        return [_without_prefix(v, prefix, marker) for v in node]
    if isinstance(node, str) and prefix and node.startswith(prefix):
        return marker + node[len(prefix):]
    return node


def drop_keys(content: dict[str, Any], dotted_keys: tuple[str, ...]) -> dict[str, Any]:
    """``content`` (a plain nested dict, changed in place) without the ``dotted_keys`` it has, nor the
    :data:`INERT_WHEN_OFF` keys at their off value."""
    for dotted in (*dotted_keys, *INERT_WHEN_OFF):
        *parents, last = dotted.split(".")
        node: Any = content
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and last in node and (dotted in dotted_keys or node[last] == INERT_WHEN_OFF[dotted]):
            node.pop(last)
    return content


def config_hash(cfg: DictConfig) -> str:
    """A stable hash of the resolved config, without :data:`CONFIG_HASH_IGNORED` and the run dir's path.

    Paths below the run dir and below ``paths.root_dir`` are hashed relative to them, so a study
    resumed from another checkout (another machine, the records under ``experiments/results/``)
    keeps its jobs.
    """
    content = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(content, dict)
    paths = content.get("paths") or {}
    content = _without_prefix(content, str(paths.get("output_dir") or ""))
    content = _without_prefix(content, str(paths.get("root_dir") or ""), "<root_dir>")
    drop_keys(content, CONFIG_HASH_IGNORED)
    payload = json.dumps(content, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]
