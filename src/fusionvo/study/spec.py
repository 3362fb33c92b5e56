"""What a study is: ``conf/study/<name>.yaml`` as a checked :class:`Study`, and :class:`Options`.

``conf/study.yaml`` composes one ``study`` option (``study=quick``) with the options of a run of it
(:class:`Options`: resume, retry_failed, sweep_dir, ...). The jobs it trains and their commands are
:mod:`fusionvo.study.commands`; the keys the study sets itself (:data:`STUDY_SET_KEYS`) are refused among
``study.overrides``, so study.json says what ran.

Starts are blocks: ``study.start.seeds`` trains one shared start per seed, and job seed ``s`` starts from
``start.seeds[s % len(start.seeds)]`` (:meth:`Study.start_seed`), so every seed of every row belongs to
one start and the rows of a seed are paired within it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from fusionvo.utils.cli import CONF_DIR

DESIGNS = ("joint", "controlled")
POSE_INITS = ("none", "start", "trunks")
#: The pose start of a design whose ``study.pose_init`` is null; those a design allows.
DESIGN_POSE_INITS = {"joint": ("none", POSE_INITS), "controlled": ("trunks", ("none", "trunks"))}
TEST_PROTOCOLS = ("test_split",)
#: Override keys the study sets from its own keys: given among ``study.overrides`` they are refused.
STUDY_SET_KEYS = {
    "experiment": "study.experiment", "variant": "study.rows", "seed": "study.seeds",
    "model.depth_init": "study.start", "model.depth_frozen_steps": "study.depth_frozen_steps",
    "model.pose_init": "study.pose_init", "model.pose_init_parts": "study.pose_init",
    "model.freeze_depth": "study.design", "hydra.sweep.dir": "sweep_dir", "hydra.sweep.subdir": "the job names",
    "skip_completed": "resume", "skip_failed": "retry_failed", "resume_interrupted": "resume",
}


@dataclass(frozen=True)
class Study:
    """The validated ``study`` node: the keys of ``conf/study/default.yaml``, ``start.*`` flattened."""

    name: str
    experiment: str
    design: str
    commit: str | None
    start_use: bool
    start_experiment: str
    start_checkpoint: str | None
    start_seeds: tuple[int, ...]
    depth_frozen_steps: int
    pose_init: str
    rows: tuple[str, ...]
    seeds: tuple[int, ...]
    overrides: tuple[str, ...]
    test_protocol: str
    test_data: str | None
    test_heldout: str | None
    test_heldout_overrides: tuple[str, ...] = ()
    #: Seeds that train only some rows (seed → rows, in ``rows`` order); every other seed trains every row.
    seed_rows: Mapping[int, tuple[str, ...]] = field(default_factory=dict)

    @classmethod
    def from_config(cls, node: DictConfig, extra: Sequence[str] = ()) -> Study:
        """Read and check ``node``; ``extra`` train overrides are appended to ``overrides``.

        Raises:
            ValueError: one line naming the key, its value and what is expected.
        """
        node = node.copy()
        given = node.get("overrides")
        overrides = [*(OmegaConf.to_container(given, resolve=False) if given is not None else []), *extra]
        with open_dict(node):
            node.pop("overrides", None)  # train overrides keep their ${...} for fusionvo.train to resolve
        raw: dict[str, Any] = OmegaConf.to_container(node, resolve=True)
        start, test = raw.get("start") or {}, raw.get("test") or {}
        seeds, start_seeds = raw.get("seeds"), start.get("seeds", [0])
        seeds, start_seeds = ([v] if isinstance(v, int) else v for v in (seeds, start_seeds))
        study = cls(
            name=str(raw.get("name") or ""), experiment=str(raw.get("experiment") or ""),
            design=str(raw.get("design")), commit=None if raw.get("commit") is None else str(raw["commit"]),
            start_use=bool(start.get("use", True)), start_experiment=str(start.get("experiment") or ""),
            start_checkpoint=start.get("checkpoint"), start_seeds=tuple(start_seeds or ()),
            depth_frozen_steps=raw.get("depth_frozen_steps"),
            pose_init=str(raw.get("pose_init") or DESIGN_POSE_INITS.get(str(raw.get("design")), ("none",))[0]),
            rows=tuple(raw.get("rows") or ()),
            seeds=tuple(seeds or ()), overrides=tuple(str(o) for o in overrides),
            test_protocol=str(test.get("protocol")), test_data=test.get("data"), test_heldout=test.get("heldout"),
            test_heldout_overrides=tuple(str(o) for o in test.get("heldout_overrides") or ()),
            seed_rows=_seed_rows(raw.get("seed_rows"), tuple(raw.get("rows") or ()), tuple(seeds or ())),
        )
        study.check()
        return study

    def check(self) -> None:
        """Raise ValueError naming the first key without a value the runner can train."""
        if not self.name or "/" in self.name:
            raise ValueError(f"study.name={self.name!r}: expected a folder name")
        if self.design not in DESIGNS:
            raise ValueError(f"study.design={self.design}: expected one of {', '.join(DESIGNS)}")
        allowed = DESIGN_POSE_INITS[self.design][1]
        if self.pose_init not in allowed:  # controlled: one rule for every row (start leaves middle's fresh)
            raise ValueError(f"study.pose_init={self.pose_init}: with study.design={self.design} expected one "
                             f"of {', '.join(allowed)}")
        if self.design == "controlled" and not self.start_use:
            raise ValueError("study.design=controlled freezes the shared start's depth net: not with "
                             "study.start.use=false")
        if self.pose_init != "none" and not self.start_use:
            raise ValueError(f"study.pose_init={self.pose_init} starts the pose nets from the shared start: "
                             "not with study.start.use=false")
        if not isinstance(self.depth_frozen_steps, int) or self.depth_frozen_steps < 0:
            raise ValueError(f"study.depth_frozen_steps={self.depth_frozen_steps!r}: expected an integer >= 0")
        if not self.rows or not all(isinstance(r, str) and r for r in self.rows):
            raise ValueError(f"study.rows={list(self.rows)}: expected a list of conf/variant/ options")
        if not self.seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in self.seeds):
            raise ValueError(f"study.seeds={list(self.seeds)}: expected a list of integers, e.g. [0,1,2]")
        if not self.start_seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in self.start_seeds) \
                or len(set(self.start_seeds)) != len(self.start_seeds):
            raise ValueError(f"study.start.seeds={list(self.start_seeds)}: expected a list of distinct integers, "
                             "one shared start each, e.g. [0,1]")
        if self.start_checkpoint is not None and len(self.start_seeds) > 1:
            raise ValueError(f"study.start.checkpoint={self.start_checkpoint} is one start: not with "
                             f"study.start.seeds={list(self.start_seeds)} (give one seed, or no checkpoint)")
        if self.test_heldout is not None and not (Path(CONF_DIR) / "data" / f"{self.test_heldout}.yaml").is_file():
            raise ValueError(f"study.test.heldout={self.test_heldout}: expected a conf/data option of held-out "
                             "drives (heldout), or null")
        if self.test_protocol not in TEST_PROTOCOLS or self.test_data is not None:
            raise ValueError(f"study.test: protocol={self.test_protocol}, data={self.test_data}: "
                             f"today's protocol is test_split with data null (the training data's test split)")
        for text, (key, _) in zip(self.overrides, parsed_overrides(self.overrides)):
            owner = next((v for k, v in STUDY_SET_KEYS.items() if key == k or key.startswith(f"{k}.")), None)
            if owner is not None:
                raise ValueError(f"study.overrides: {text!r}: the study sets {key} itself; give it as {owner}")

    def as_config(self) -> dict[str, Any]:
        """The study in the shape of its YAML (study.json records it)."""
        flat = asdict(self)
        flat["seed_rows"] = {seed: list(rows) for seed, rows in self.seed_rows.items()}
        start = {"use": flat.pop("start_use"), "experiment": flat.pop("start_experiment"),
                 "checkpoint": flat.pop("start_checkpoint"), "seeds": list(flat.pop("start_seeds"))}
        test = {"protocol": flat.pop("test_protocol"), "data": flat.pop("test_data"),
                "heldout": flat.pop("test_heldout"), "heldout_overrides": list(flat.pop("test_heldout_overrides"))}
        return {**{k: list(v) if isinstance(v, tuple) else v for k, v in flat.items()}, "start": start, "test": test}

    def start_seed(self, seed: int) -> int:
        """The seed of the shared start job seed ``seed`` trains from: ``start.seeds[seed % len]``.

        >>> Study.from_config(compose_study(["study.start.seeds=[0,1]"])[0].study).start_seed(3)
        1
        """
        return self.start_seeds[seed % len(self.start_seeds)]

    def rows_of(self, seed: int) -> list[tuple[int, str]]:
        """The rows job seed ``seed`` trains, each with its number in ``rows`` (its job ``seed<S>-<n>``).

        >>> Study.from_config(compose_study(["study.rows=[rgb,depth,mlf]", "study.seeds=[0,4]",
        ...                                  "study.seed_rows={4:[mlf,rgb]}"])[0].study).rows_of(4)
        [(0, 'rgb'), (2, 'mlf')]
        """
        rows = self.seed_rows.get(seed, self.rows)
        return [(num, row) for num, row in enumerate(self.rows) if row in rows]

    def seeds_of_start(self, start_seed: int) -> list[int]:
        """The study's job seeds that train from the start of ``start_seed``."""
        return [seed for seed in self.seeds if self.start_seed(seed) == start_seed]


def _seed_rows(given: Any, rows: tuple[str, ...], seeds: tuple[int, ...]) -> dict[int, tuple[str, ...]]:
    """``study.seed_rows`` checked: each key a seed of ``seeds``, each value some of ``rows`` (kept in their order).

    Raises:
        ValueError: one line naming the key or row and what is expected.
    """
    if given is None:
        return {}
    if not isinstance(given, dict):
        raise ValueError(f"study.seed_rows={given!r}: expected seed: [rows], e.g. {{4: [rgb, mlf]}}, or null")
    checked = {}
    for seed, some in given.items():
        if not isinstance(seed, int) or isinstance(seed, bool) or seed not in seeds:
            raise ValueError(f"study.seed_rows: {seed!r}: expected one of study.seeds={list(seeds)}")
        some = [some] if isinstance(some, str) else some
        unknown = [row for row in some or () if row not in rows]
        if not some or unknown:
            raise ValueError(f"study.seed_rows: {seed}: {some!r}: expected some of study.rows={list(rows)}"
                             + (f" ({unknown[0]!r} is none of them)" if unknown else ""))
        checked[seed] = tuple(row for row in rows if row in some)
    return checked


@dataclass(frozen=True)
class Options:
    """How one run of a study goes: the top-level keys of ``conf/study.yaml``."""

    resume: bool = False
    retry_failed: bool = False
    sweep_dir: str | None = None
    results_dir: str | None = None
    report_only: bool = False
    archive_only: bool = False
    dry_run: bool = False
    root_dir: str | None = None
    reproduce: str | None = None

    @classmethod
    def from_config(cls, cfg: DictConfig) -> Options:
        return cls(**{f.name: cfg.get(f.name, f.default) for f in fields(cls)})


def compose_study(overrides: Sequence[str] = (), conf_dir: str | Path | None = None) -> tuple[DictConfig, str]:
    """``conf/study.yaml`` with Hydra-style ``overrides``; also the ``study`` option it picked."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(conf_dir or CONF_DIR), version_base="1.3"):
        cfg = compose("study", overrides=list(overrides), return_hydra_config=True)
    choice = str(cfg.hydra.runtime.choices.get("study"))
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg, choice


def load_study(overrides: Sequence[str] = (), extra: Sequence[str] = (),
               conf_dir: str | Path | None = None) -> tuple[Study, Options, str]:
    """:class:`Study` and :class:`Options` of ``overrides``, ``extra`` appended to ``study.overrides``."""
    cfg, choice = compose_study(overrides, conf_dir)
    return Study.from_config(cfg.study, extra), Options.from_config(cfg), choice


def parsed_overrides(texts: Sequence[str]) -> list[tuple[str, Any]]:
    """``(key, Hydra Override)`` of each override, the key without its ``+``/``~`` prefix.

    Raises:
        ValueError: an override Hydra cannot parse, named.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    parser = OverridesParser.create()
    parsed = []
    for text in texts:
        try:
            override = parser.parse_override(text)
        except HydraException as err:
            raise ValueError(f"study.overrides: {text!r}: {str(err).splitlines()[0]}") from None
        parsed.append((override.key_or_group.removeprefix("+").removeprefix("~"), override))
    return parsed
