"""CLI: ``python -m fusionvo.data.synthetic out=DIR [config=FILE.yaml] [force=true] [progress=false] [debug=true] key=value ...``

``key=value`` pairs override SyntheticConfig fields (OmegaConf dotlist, type-checked); ``config`` loads a
YAML of fields first (e.g. conf/data/synthetic_generator/paper.yaml). Without ``force=true`` an existing
dataset with the same fingerprint is kept.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from .config import SyntheticConfig, dataset_fingerprint
from .writer import ensure_synthetic_dataset, generate_dataset

CLI_KEYS = ("out", "config", "force", "progress", "debug")  # debug: the error policy's (utils.cli)


def parse_args(argv: list[str]) -> tuple[SyntheticConfig, Path, bool, bool]:
    """Split CLI-only keys from config overrides; returns (cfg, out, force, progress)."""
    cli: dict[str, str] = {}
    overrides: list[str] = []
    for arg in argv:
        if "=" not in arg:
            raise ValueError(f"argument {arg!r}: expected key=value (e.g. out=data/synthetic height=96)")
        key, value = arg.split("=", 1)
        (cli.__setitem__(key, value) if key in CLI_KEYS else overrides.append(arg))
    if "out" not in cli:
        raise ValueError("missing out=DIR: the directory to write the dataset to")
    schema = OmegaConf.structured(SyntheticConfig)
    try:
        if "config" in cli:
            path = Path(cli["config"])
            if not path.is_file():
                raise FileNotFoundError(f"config={path}: no such YAML file")
            loaded = OmegaConf.load(path)
            loaded = {k: v for k, v in OmegaConf.to_container(loaded).items() if not str(k).startswith("_")}
            schema = OmegaConf.merge(schema, loaded)
        merged = OmegaConf.merge(schema, OmegaConf.from_dotlist(overrides))
        cfg = OmegaConf.to_object(merged)
    except OmegaConfBaseException as err:
        from fusionvo.utils.cli import one_line

        raise ValueError(f"bad synthetic generator config: {one_line(err)}") from err
    truthy = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
    flags = {}
    for key, default in (("force", False), ("progress", True)):
        value = cli.get(key, str(default)).lower()
        if value not in truthy:
            raise ValueError(f"{key}={cli[key]!r}: expected true or false")
        flags[key] = truthy[value]
    return cfg, Path(cli["out"]), flags["force"], flags["progress"]


def generate(argv: list[str]) -> int:
    """The CLI's work: parse the arguments, generate (or keep) the dataset."""
    cfg, out, force, progress = parse_args(argv)
    start = time.perf_counter()
    make = generate_dataset if force else ensure_synthetic_dataset
    root = make(cfg, out, progress=progress)
    print(f"synthetic dataset {dataset_fingerprint(cfg)} at {root} ({time.perf_counter() - start:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m fusionvo.data.synthetic ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a
    failure ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli` (bad input: one line, 2)."""
    from fusionvo.utils.cli import run_main

    return run_main(generate, argv, prog="fusionvo.data.synthetic")


if __name__ == "__main__":
    sys.exit(main())
