"""Which published results still describe today's configs, and the index of the findings.

For every run folder under ``experiments/results`` that holds ``.hydra/overrides.yaml`` and a config
(``config.yaml``, the run's resolved one, or else ``.hydra/config.yaml``), this composes today's
``conf/train.yaml`` with the same overrides (Hydra's compose API, plus ``paths.root_dir=<checkout>`` and
``paths.output_dir=.``), resolves both, and lists the keys whose values differ. An override whose key or
group option no longer exists is left out of the composition and listed as a difference. Left out of the
comparison: ``paths``, ``logger``, ``hydra``, the bookkeeping callbacks (``image_panels``, ``run_outputs``,
``progress_bar``, ``model_summary``, ``lr_monitor``, and the trainer's switches for the last two) and
path-valued strings. A key that only one side has (added since with a default, or dropped) is shown with
``--verbose`` but decides nothing: what it changed shows in the keys that remain.

    python experiments/check_records.py              # one line per record: current | stale: key=recorded->today, ...
    python experiments/check_records.py --verbose    # every differing key, and the keys only one side has
    python experiments/check_records.py --markdown   # the rows of experiments/results/README.md's index
    python experiments/check_records.py --write      # rewrite the index in experiments/results/README.md

The index has one row per finding. A finding is a block of ``- Finding:``, ``- Question:``, ``- Command:``,
``- Commit:`` lines in a results ``.md`` (under the heading it belongs to), with either ``- Records: <folder>``
(its status is that of the run records below the folder) or ``- Settings: `<overrides>``` (the settings it
was measured at: group choices such as ``experiment=synthetic_quick`` and ``seed=`` pick today's composition,
every other ``key=value`` is compared with it), or a fixed ``- Status:``. A generated study report
(``<name>/report.md`` beside ``study.json``) gets its row from ``study.json``, ``report.csv`` and its records.

Resolvers a config names that this process does not have (e.g. ones a later code base dropped) resolve to a
placeholder string, so the script runs on any state of ``conf/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import shlex
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
RESULTS = ROOT / "experiments" / "results"
INDEX = RESULTS / "README.md"
INDEX_START, INDEX_END = "<!-- index:start -->", "<!-- index:end -->"

SKIP_PREFIXES = ("paths", "logger", "hydra", "callbacks.image_panels", "callbacks.run_outputs",
                 "callbacks.progress_bar", "callbacks.model_summary", "callbacks.lr_monitor",
                 "trainer.enable_progress_bar", "trainer.enable_model_summary")
BUILTIN_RESOLVERS = {"oc", "hydra", "now"}
PATH_STARTS = ("/", "./", "../", "~", "data/", "logs/", "conf/", "experiments/", "outputs/")
PATH_ENDS = (".ckpt", ".pt", ".pth")
FIELDS = ("Question", "Finding", "Command", "Commit", "Records", "Settings", "Status")
FIELD_LINE = re.compile(r"- ({}): (.*)$".format("|".join(FIELDS)))
SHOWN_KEYS = 5
# The study's own overrides (run_study.py adds them to every job); the rest of a job command is the user's.
STUDY_KEYS = ("experiment", "hydra.", "seed=", "skip_completed", "skip_failed", "model.depth_init", "model.pose_init",
              "model.depth_frozen_steps", "resume_interrupted")


# --------------------------------------------------------------------------------------------- configs

def _stub_resolvers(texts: list[str]) -> None:
    """A placeholder resolver for every ``${name:...}`` these texts use that OmegaConf does not know."""
    for name in sorted({m.split(".")[0] for t in texts for m in re.findall(r"\$\{([\w.]+):", t)}):
        if name not in BUILTIN_RESOLVERS and not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, lambda *args, _n=name: f"<{_n}:{','.join(map(str, args))}>")


def _conf_texts() -> list[str]:
    return [p.read_text() for p in CONF.rglob("*.yaml")]


def _is_path(value: Any) -> bool:
    if not isinstance(value, str):
        return False
    return (value == "." or value.startswith(PATH_STARTS) or value.endswith(PATH_ENDS)
            or str(ROOT) in value)


def _skipped(key: str) -> bool:
    return any(key == p or key.startswith(p + ".") for p in SKIP_PREFIXES)


def _resolve(cfg: DictConfig) -> dict[str, Any]:
    """The config as plain values, without the skipped subtrees; a leaf that does not resolve reads
    ``<unresolved>``."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    for prefix in ("logger", "hydra", *[p for p in SKIP_PREFIXES if p.startswith("callbacks.")]):
        parent, _, leaf = prefix.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        if isinstance(node, DictConfig) and leaf in node:
            node.pop(leaf)
    try:
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except Exception:  # noqa: BLE001 - one bad interpolation must not hide the rest
        return _resolve_leaves(cfg)


def _resolve_leaves(node: Any) -> Any:
    if isinstance(node, DictConfig):
        out = {}
        for key in node.keys():
            try:
                out[key] = _resolve_leaves(node[key])
            except Exception:  # noqa: BLE001
                out[key] = "<unresolved>"
        return out
    if isinstance(node, ListConfig):
        try:
            return OmegaConf.to_container(node, resolve=True)
        except Exception:  # noqa: BLE001
            return "<unresolved>"
    return node


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted keys to leaf values (lists are leaves)."""
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(flatten(value, f"{prefix}{key}."))
        if not tree and prefix:
            out[prefix[:-1]] = {}
        return out
    return {prefix[:-1]: tree}


def _has_key(cfg: DictConfig, key: str) -> bool:
    node: Any = cfg
    for part in key.split("."):
        if not isinstance(node, DictConfig) or part not in node:
            return False
        node = node._get_node(part)
    return True


def _aliases(node: Any, prefix: str = "") -> dict[str, str]:
    """Keys whose value is a bare ``${other.key}`` in this (unresolved) config: key -> other.key."""
    out: dict[str, str] = {}
    if isinstance(node, DictConfig):
        for key in node.keys():
            child = node._get_node(key)
            if isinstance(child, (DictConfig, ListConfig)):
                out.update(_aliases(child, f"{prefix}{key}."))
            else:
                match = re.fullmatch(r"\$\{([\w.]+)\}", str(child._value()))
                if match:
                    out[f"{prefix}{key}"] = match.group(1)
    return out


def _alias_target(key: str, aliases: dict[str, str]) -> str | None:
    """The key this one repeats, through an alias of itself or of a parent (``model.pose_net: ${fusion.pose_net}``)."""
    parts = key.split(".")
    for i in range(len(parts), 0, -1):
        head = ".".join(parts[:i])
        if head in aliases:
            return ".".join([aliases[head], *parts[i:]])
    return None


_COMPOSED: dict[tuple[str, ...], tuple[dict[str, Any], list[str], dict[str, str]]] = {}


def compose_today(overrides: list[str]) -> tuple[dict[str, Any], list[str], dict[str, str]]:
    """Today's resolved ``train`` config with these overrides, the overrides that no longer apply, and
    today's aliases (keys that only repeat another key)."""
    if tuple(overrides) not in _COMPOSED:
        _COMPOSED[tuple(overrides)] = _compose_today(overrides)
    return _COMPOSED[tuple(overrides)]


def _compose_today(overrides: list[str]) -> tuple[dict[str, Any], list[str], dict[str, str]]:
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    groups, keys, gone = [], [], []
    for text, override in zip(overrides, parsed):
        name = override.key_or_group
        if (CONF / name).is_dir():
            value = override.value()
            options = value if isinstance(value, list) else [value]
            if all(o is None or (CONF / name / f"{o}.yaml").is_file() for o in options):
                groups.append(text)
            else:
                gone.append(f"{text} (no such option today)")
        else:
            keys.append((text, override))
    base = [f"paths.root_dir={ROOT}", "paths.output_dir=."]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=groups + base)
        applied = []
        for text, override in keys:
            if override.is_add() or _has_key(cfg, override.key_or_group):
                applied.append(text)
            else:
                gone.append(f"{text} (no such key today)")
        if applied:
            cfg = compose("train", overrides=groups + applied + base)
    return flatten(_resolve(cfg)), gone, _aliases(cfg)


def load_recorded(run: Path) -> dict[str, Any]:
    resolved = run / "config.yaml"
    cfg = OmegaConf.load(resolved if resolved.is_file() else run / ".hydra" / "config.yaml")
    if not resolved.is_file():
        OmegaConf.set_struct(cfg, False)
        cfg.paths = {"root_dir": str(ROOT), "data_dir": "data", "log_dir": "logs", "output_dir": "."}
    return flatten(_resolve(cfg))


def compare(recorded: dict[str, Any], today: dict[str, Any], aliases: dict[str, str] | None = None
            ) -> tuple[list[tuple[str, Any, Any]], list[str], list[str]]:
    """(keys both have with other values, keys only the record has, keys only today's config has); a key
    that only repeats another differing key (``model.loss.min_depth: ${model.min_depth}``) is left out."""
    differ, removed, added = [], [], []
    for key in recorded.keys() | today.keys():
        if _skipped(key):
            continue
        if key not in today:
            removed.append(key)
        elif key not in recorded:
            added.append(key)
        elif recorded[key] != today[key] and not (_is_path(recorded[key]) or _is_path(today[key])):
            differ.append((key, recorded[key], today[key]))
    keys = {d[0] for d in differ}
    differ = [d for d in differ if _alias_target(d[0], aliases or {}) not in keys]
    order = list(today) + list(recorded)
    differ.sort(key=lambda d: order.index(d[0]))
    return differ, sorted(removed), sorted(added)


_ABSENT = object()


def _fmt(value: Any) -> str:
    return "(absent)" if value is _ABSENT else json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def run_folders(results: Path) -> list[Path]:
    return sorted(p.parent.parent for p in results.rglob(".hydra/overrides.yaml")
                  if (p.parent.parent / "config.yaml").is_file() or (p.parent / "config.yaml").is_file())


def check_run(run: Path) -> dict[str, Any]:
    """{'differ': [(key, recorded, today)], 'removed', 'added', 'error'} for one run folder."""
    overrides = [str(o) for o in (yaml.safe_load((run / ".hydra" / "overrides.yaml").read_text()) or [])]
    try:
        today, gone, aliases = compose_today(overrides)
        recorded = load_recorded(run)
    except Exception as err:  # noqa: BLE001 - a conf/ in the middle of an edit: say so, go on
        return {"differ": [], "removed": [], "added": [], "error": f"{type(err).__name__}: {err}".splitlines()[0]}
    differ, removed, added = compare(recorded, today, aliases)
    differ = [(g, "", "") for g in gone] + differ
    return {"differ": differ, "removed": removed, "added": added, "error": None}


def describe(differ: list[tuple[str, Any, Any]], limit: int | None = SHOWN_KEYS) -> str:
    parts = [k if (r, t) == ("", "") else f"{k}={_fmt(r)}->{_fmt(t)}" for k, r, t in differ]
    more = len(parts) - limit if limit is not None and len(parts) > limit else 0
    return ", ".join(parts[:limit] if more else parts) + (f", … (+{more} more)" if more else "")


def folder_status(folder: Path, cache: dict[Path, dict[str, Any]]) -> str:
    """``current`` or ``stale (n/N records): key=recorded->today, ...`` over the run records below folder."""
    runs = run_folders(folder)
    if not runs:
        return f"no run records under {folder.relative_to(RESULTS).as_posix()}"
    checks = [cache.setdefault(r, check_run(r)) for r in runs]
    errors = [c["error"] for c in checks if c["error"]]
    if errors:
        return f"not checked: {errors[0]}"
    stale = [c for c in checks if c["differ"]]
    if not stale:
        return "**current**"
    counts: Counter[tuple[str, str, str]] = Counter()
    seen: list[tuple[str, str, str]] = []          # in config order, for a stable order among equal counts
    for c in stale:
        for k, r, t in c["differ"]:
            item = (k, _fmt(r), _fmt(t))
            counts[item] += 1
            if item not in seen:
                seen.append(item)
    keys: list[tuple[str, Any, Any]] = []
    for key, r, t in sorted(seen, key=lambda item: (-counts[item], seen.index(item))):
        if key not in [k for k, _, _ in keys]:
            keys.append((key, r, t))
    return f"**stale** ({len(stale)}/{len(checks)} records): " + describe(keys)


# -------------------------------------------------------------------------------------------- findings

def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*~]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text, flags=re.UNICODE)
    return text.replace(" ", "-")


def findings(md: Path) -> list[dict[str, str]]:
    """The finding blocks of a results .md: its fields, the heading above it and that heading's anchor."""
    out, heading, block = [], "", None
    lines = md.read_text().splitlines()
    for line in lines + [""]:
        match = FIELD_LINE.match(line)
        if match:
            if block is None:
                block = {"heading": heading}
            block[match.group(1)] = match.group(2).strip()
            continue
        if block is not None:
            if "Finding" in block:
                out.append(block)
            block = None
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
    return out


def _parse_value(text: str) -> Any:
    """A value as an override gives it (OmegaConf's YAML: ``2e-4`` is a float, ``00:00:16:00`` a string)."""
    from omegaconf._utils import get_yaml_loader

    if ":" in text and not text.startswith(("[", "{")):
        return text
    return yaml.load(text, Loader=get_yaml_loader())


def _cell(text: str) -> str:
    """Text for a Markdown table cell: a bare ``|`` would end the cell."""
    return re.sub(r"(?<!\\)\|", r"\\|", text)


def settings_status(settings: str) -> str:
    """Compare ``key=value`` settings with today's composition of the group choices among them."""
    tokens = shlex.split(settings.strip().strip("`"))
    # Group choices and the seed pick the run and are composed; every other key is compared with today's.
    groups = [t for t in tokens if (CONF / t.split("=", 1)[0].lstrip("+")).is_dir() or t.startswith("seed=")]
    wanted = [t.split("=", 1) for t in tokens if t not in groups]
    try:
        today, gone, _ = compose_today(groups)
    except Exception as err:  # noqa: BLE001
        return f"not checked: {type(err).__name__}: {err}".splitlines()[0]
    differ: list[tuple[str, Any, Any]] = [(g, "", "") for g in gone]
    for key, text in wanted:
        value = _parse_value(text)
        now = today.get(key, _ABSENT)
        if now is _ABSENT or now != value:
            differ.append((key, value, now))
    return "**current**" if not differ else "**stale**: " + describe(differ)


def study_row(report: Path, cache: dict[Path, dict[str, Any]]) -> str:
    """The index row of a generated study report, from study.json, report.csv and the job records."""
    folder = report.parent
    study = json.loads((folder / "study.json").read_text())
    name, seeds = study.get("name", folder.name), study.get("seeds") or []
    command = ["python", "experiments/run_study.py"]
    if name != "fusion_study":
        command += ["--name", name]
    command += ["--seeds", ",".join(map(str, seeds))]
    if study.get("pose_start"):
        command.append("--pose-start")
    user = []
    for line in study.get("commands") or []:
        user += [a for a in line if "=" in a and not a.startswith(STUDY_KEYS)]
    if user:
        command += ["--", *dict.fromkeys(user)]
    rows = list(csv.DictReader((folder / "report.csv").open())) if (folder / "report.csv").is_file() else []
    variants = [r for r in rows if r.get("kind") == "variant" and r.get("status") == "ok" and r.get("avg_t_rel")]
    straight = next((r for r in rows if r.get("kind") == "baseline"), None)
    finding = (f"{len(study.get('finished_jobs') or [])} jobs, seed{'s' if len(seeds) > 1 else ''} "
               f"{','.join(map(str, seeds))}")
    if variants:
        best_t = min(variants, key=lambda r: float(r["avg_t_rel"]))
        best_r = min(variants, key=lambda r: float(r["avg_rpe_trans"]))
        finding += (f"; lowest test t_rel {best_t['label']} {float(best_t['avg_t_rel']):.2f} %, lowest RPE t "
                    f"{best_r['label']} {float(best_r['avg_rpe_trans']):.3f} m")
        if straight:
            finding += (f" (straight motion {float(straight['avg_t_rel']):.2f} %, "
                        f"{float(straight['avg_rpe_trans']):.3f} m)")
    if (study.get("test") or {}).get("heldout"):
        finding += "; the held-out drives (the primary protocol) in the report"
    commit, date = f"`{str(study.get('commit') or '')[:7]}`", str(study.get("date") or "")[:10]
    trained = (study.get("jobs_trained_by") or {}).get("commit") or []
    if trained and trained != [study.get("commit")]:  # a report made later than its jobs (report_only)
        commit = f"jobs {', '.join(f'`{c[:7]}`' for c in trained)}; report {commit}"
    command_text = study.get("command") or shlex.join(command)
    rel = report.relative_to(RESULTS).as_posix()
    return (f"| [{rel}]({rel}) | {_cell(finding)} | `{command_text}` | {commit} ({date}) | "
            f"{_cell(folder_status(folder, cache))} |")


def index_rows() -> list[str]:
    cache: dict[Path, dict[str, Any]] = {}
    rows = ["| finding | what it shows | command | commit | status |", "|---|---|---|---|---|"]
    for md in sorted(RESULTS.rglob("*.md"), key=lambda p: (len(p.relative_to(RESULTS).parts), p.as_posix())):
        if md == INDEX:
            continue
        rel = md.relative_to(RESULTS).as_posix()
        if md.name == "report.md" and (md.parent / "study.json").is_file():
            rows.append(study_row(md, cache))
            continue
        for block in findings(md):
            if "Records" in block:
                status = folder_status(RESULTS / block["Records"].strip("`/ "), cache)
            elif "Status" in block:
                status = block["Status"]
            elif "Settings" in block:
                status = settings_status(block["Settings"])
            else:
                status = "—"
            anchor = f"#{slug(block['heading'])}" if block["heading"] else ""
            title = block["heading"] or rel
            cells = [f"[{rel}]({rel}{anchor}): {title}", block["Finding"], block.get("Command", "—"),
                     block.get("Commit", "—"), status]
            rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return rows


def write_index(rows: list[str]) -> None:
    text = INDEX.read_text()
    start, end = text.index(INDEX_START) + len(INDEX_START), text.index(INDEX_END)
    INDEX.write_text(text[:start] + "\n" + "\n".join(rows) + "\n" + text[end:])


# ---------------------------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--markdown", action="store_true", help="print the index rows of experiments/results/README.md")
    parser.add_argument("--write", action="store_true", help="rewrite the index in experiments/results/README.md")
    parser.add_argument("--verbose", action="store_true", help="every differing key, and keys only one side has")
    args = parser.parse_args(argv)
    _stub_resolvers(_conf_texts() + [p.read_text() for p in RESULTS.rglob("config.yaml")])
    if args.markdown or args.write:
        rows = index_rows()
        if args.write:
            write_index(rows)
        if args.markdown:
            print("\n".join(rows))
        return 0
    for run in run_folders(RESULTS):
        check = check_run(run)
        rel = run.relative_to(RESULTS).as_posix()
        if check["error"]:
            print(f"{rel}: not checked: {check['error']}")
            continue
        print(f"{rel}: " + ("current" if not check["differ"] else
                            "stale: " + describe(check["differ"], None if args.verbose else SHOWN_KEYS)))
        if args.verbose:
            for label in ("removed", "added"):
                if check[label]:
                    print(f"  only {'in the record' if label == 'removed' else 'today'}: {', '.join(check[label])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
