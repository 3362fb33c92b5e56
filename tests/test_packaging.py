"""A built package (``pip install .``, not editable) runs ``python -m fusionvo.train`` from any folder:
the wheel carries the configs (setup.py copies ``conf/`` to ``fusionvo/conf``)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO, tiny_train_overrides


def test_a_non_editable_install_trains_from_any_folder(tiny_dataset: Path, tmp_path: Path) -> None:
    source = tmp_path / "source"  # a copy: the build must not leave build/ in the checkout
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(REPO / name, source / name)
    for name in ("src", "conf"):
        shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    target = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target",
         str(target), str(source)], capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (target / "fusionvo" / "conf" / "train.yaml").is_file()
    shutil.rmtree(source)  # nothing may be read from a checkout now

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target), "PYTHONUNBUFFERED": "1"}
    where = subprocess.run([sys.executable, "-c", "import fusionvo.utils.cli as c; print(c.__file__, c.CONF_DIR)"],
                           cwd=elsewhere, env=env, capture_output=True, text=True)
    module_file, conf_dir = where.stdout.split()
    assert module_file.startswith(str(target)) and conf_dir == str(target / "fusionvo" / "conf")

    args = [*tiny_train_overrides(tiny_dataset), "fusion=rgb", "test=false", "hydra.run.dir=run"]
    run = subprocess.run([sys.executable, "-m", "fusionvo.train", *args], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (elsewhere / "run" / "metrics.json").is_file() and (elsewhere / "run" / "checkpoints").is_dir()
