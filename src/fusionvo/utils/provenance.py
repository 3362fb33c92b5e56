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
#: What a run's identity leaves out: where and how it is kept and shown, never what it learns. Everything
#: else of the resolved config is its identity, so a new option needs no entry here to be hashed.
RESULT_NEUTRAL: tuple[str, ...] = (
    "paths", "logger", "debug", "skip_completed", "skip_failed", "resume_interrupted",
    "callbacks.image_panels", "callbacks.run_outputs", "callbacks.progress_bar", "callbacks.model_summary",
    "callbacks.lr_monitor", "callbacks.run_plan",
)
_SOURCE = Path(__file__).resolve().parents[1]
#: What the code digest covers: the package's Python and the configs it composes.
CODE_GLOBS: tuple[tuple[str, str], ...] = (("src/fusionvo", "*.py"), ("conf", "*.yaml"))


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
    return {"cpu": cpu, "cpu_isa": cpu_isa(), "cpu_count": os.cpu_count(), "gpu": gpus[0] if gpus else None,
            "gpu_count": len(gpus)}


#: ``/proc/cpuinfo`` flags that decide how fast a step runs, fastest first (AMX, AVX-512 bf16, AVX-512, AVX2).
ISA_FLAGS: tuple[tuple[str, str], ...] = (("amx_bf16", "AMX"), ("avx512_bf16", "AVX-512 bf16"),
                                          ("avx512f", "AVX-512"), ("avx2", "AVX2"))


def cpu_isa(cpuinfo: str | None = None) -> list[str]:
    """The vector instruction sets of :data:`ISA_FLAGS` this CPU has, fastest first (``[]`` off Linux).

    "AMD EPYC" names both AVX2-only and AVX-512 machines; this tells them apart.

    >>> cpu_isa("flags : fpu avx2 avx512f avx512_bf16")
    ['AVX-512 bf16', 'AVX-512', 'AVX2']
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return []
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return [name for flag, name in ISA_FLAGS if flag in flags]


@lru_cache(maxsize=1)
def code_digest(root: str | Path | None = None) -> str:
    """A digest of the training code: every file of :data:`CODE_GLOBS` below the checkout, path and bytes.

    Two runs with one digest ran the same code and configs, whatever their commits say (a dirty tree
    included). An installed package without its checkout digests its own ``fusionvo`` folder and ``conf``.
    """
    base = Path(root) if root is not None else _SOURCE.parents[1]
    digest = hashlib.sha256()
    for folder, pattern in CODE_GLOBS:
        top = base / folder
        if not top.is_dir() and folder == "src/fusionvo":
            top = _SOURCE
        for path in sorted(top.rglob(pattern)):
            if "__pycache__" in path.parts:
                continue
            digest.update(f"{folder}/{path.relative_to(top).as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]


def provenance() -> dict[str, Any]:
    """``{"commit", "dirty", "code_digest", "versions": {package: version}, "hardware": {...}}``."""
    return {**git_state(), "code_digest": code_digest(), "versions": package_versions(), "hardware": hardware()}


def _without_prefix(node: Any, prefix: str, marker: str = "<run_dir>") -> Any:
    """``node`` with every string under ``prefix`` re-rooted at ``marker``."""
    if isinstance(node, dict):
        return {k: _without_prefix(v, prefix, marker) for k, v in node.items()}
    if isinstance(node, list):
        return [_without_prefix(v, prefix, marker) for v in node]
    if isinstance(node, str) and prefix and node.startswith(prefix):
        return marker + node[len(prefix):]
    return node


def drop_keys(content: dict[str, Any], dotted_keys: tuple[str, ...] = RESULT_NEUTRAL) -> dict[str, Any]:
    """``content`` (a plain nested dict, changed in place) without the ``dotted_keys`` it has."""
    for dotted in dotted_keys:
        *parents, last = dotted.split(".")
        node: Any = content
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(last, None)
    return content


def identity(cfg: DictConfig) -> dict[str, Any]:
    """What a run learns from: the resolved config without :data:`RESULT_NEUTRAL`, paths re-rooted.

    Paths below the run dir read ``<run_dir>/...`` and paths below ``paths.root_dir`` read
    ``<root_dir>/...``, so a study resumed from another checkout keeps its jobs.
    """
    content = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(content, dict)
    paths = content.get("paths") or {}
    content = _without_prefix(content, str(paths.get("output_dir") or ""))
    content = _without_prefix(content, str(paths.get("root_dir") or ""), "<root_dir>")
    return drop_keys(content)


def digest(content: Any) -> str:
    """A stable 20-hex-digit digest of a JSON-able ``content`` (sorted keys)."""
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:20]


def config_hash(cfg: DictConfig) -> str:
    """The digest of :func:`identity`: two runs with one hash train the same thing."""
    return digest(identity(cfg))
