"""README.md cannot drift: every command it shows composes, the cheap ones run, every make target exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from conftest import DATA

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = (README, REPO / "docs" / "extending.md")
#: Hydra entry points: module -> the conf/ file its arguments compose.
HYDRA_APPS = {"fusionvo.train": "train", "fusionvo.odometry": "odometry", "fusionvo.evaluate": "evaluate",
              "fusionvo.report": "report", "fusionvo.study": "study", "fusionvo.export": "export",
              "fusionvo.heldout": "heldout"}


def shell_commands(path: Path = README) -> list[str]:
    """Every command line of the ```bash blocks of ``path`` (comments dropped, continuations joined)."""
    commands: list[str] = []
    for block in re.findall(r"```bash\n(.*?)```", path.read_text(), flags=re.DOTALL):
        for line in block.replace("\\\n", " ").splitlines():
            command = line.split(" #", 1)[0].strip()
            if command and not command.startswith("#"):
                commands.append(command)
    return commands


def python_commands() -> list[str]:
    return [c for doc in DOCS for c in shell_commands(doc) if c.startswith("python -m fusionvo.")]


def test_the_readme_opens_with_the_two_set_up_commands() -> None:
    assert shell_commands()[:2] == ["make train", "make test"]


def test_every_make_target_the_readme_names_exists() -> None:
    targets = set(re.findall(r"^([a-z][\w-]*):", (REPO / "Makefile").read_text(), flags=re.MULTILINE))
    named = {c.split()[1] for c in shell_commands() if c.startswith("make ")}
    named |= set(re.findall(r"`make ([a-z][\w-]*)", README.read_text()))
    assert named and named <= targets, named - targets


def _split(command: str) -> tuple[str, list[str]]:
    """``(module, args)``; a multirun's sweeps (``k=a,b``) reduced to their first value, ``-m`` dropped."""
    words = shlex.split(command)
    assert words[:2] == ["python", "-m"], command
    args = words[3:]
    if "-m" in args or "--multirun" in args:
        args = [a.split(",", 1)[0] if "=" in a and not re.search(r"[\[{(]", a) else a
                for a in args if a not in ("-m", "--multirun")]
    return words[2], args


@pytest.mark.parametrize("command", python_commands())
def test_every_documented_command_composes(command: str, tmp_path: Path) -> None:
    """Hydra apps compose their arguments (``--cfg job``'s work); the others parse them."""
    module, args = _split(command)
    if module in HYDRA_APPS:
        from hydra import compose, initialize_config_dir

        from fusionvo.config_checks import check_overrides
        from fusionvo.utils.cli import CONF_DIR

        overrides = list(args)
        if module == "fusionvo.report":  # its positional DIR is dir=DIR
            overrides = [a if "=" in a else f"dir={a}" for a in overrides]
        if module == "fusionvo.train":
            check_overrides(overrides)
        if module == "fusionvo.study":
            overrides = [a for a in overrides if a != "--"]
        extra = ["paths.output_dir=."] if module == "fusionvo.train" else []
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(HYDRA_APPS[module], overrides=[*overrides, *extra])
        assert cfg is not None
    elif module == "fusionvo.convert":
        from fusionvo.convert import parse_args

        assert parse_args(args)["from"] == "mlfvo"
    elif module == "fusionvo.data.synthetic":
        from fusionvo.data.synthetic.__main__ import parse_args

        parse_args(args)
    else:
        pytest.fail(f"{command}: no check for module {module}")


def test_the_training_recipes_of_the_readme_pass_the_config_checks(tmp_path: Path) -> None:
    from conftest import compose_train
    from fusionvo.config_checks import validate_config

    checked = 0
    for command in python_commands():
        module, args = _split(command)
        if module != "fusionvo.train" or any(a.startswith(("data.root=", "ckpt_path=", "data=", "fusion=custom"))
                                             for a in args):
            continue  # those name a user's files or classes
        validate_config(compose_train(args, run_dir=tmp_path))
        checked += 1
    assert checked >= 2


def test_the_readme_evaluate_command_runs_on_published_trajectories(tmp_path: Path) -> None:
    from fusionvo.evaluate import main

    command = next(c for c in python_commands() if c.startswith("python -m fusionvo.evaluate"))
    _, args = _split(command)
    kitti = DATA / "kitti_odometry"
    args = [f"pred_dir={kitti / 'reference_trajectories' / 'SC-SfMLearner'}" if a.startswith("pred_dir=") else
            f"gt_dir={kitti / 'poses'}" if a.startswith("gt_dir=") else a for a in args]
    main([*args, f"out_dir={tmp_path}", "plots=false"])
    assert (tmp_path / "metrics.json").is_file()


def test_the_readme_study_commands_plan_their_jobs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from fusionvo.study.__main__ import main

    commands = [c for c in python_commands() if c.startswith("python -m fusionvo.study")]
    assert commands
    earlier = tmp_path / "logs" / "study" / "fusion_study" / "2026-01-01_00-00-00"  # what resume=true goes on with
    earlier.mkdir(parents=True)
    for command in commands:
        _, args = _split(command)
        if "dry_run=true" not in args:
            args = [*args, "dry_run=true"]
        main([*args, f"root_dir={tmp_path}"])
        out = capsys.readouterr().out
        assert "fusionvo.train" in out
        assert (f"[study] resuming {earlier}" in out) == ("resume=true" in args), command
