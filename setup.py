"""Packaging hook: a built wheel (``pip install .``) carries ``conf/`` as ``fusionvo/conf``.

The configs stay at the top of the checkout (they mirror ``src/fusionvo``); an editable install reads
them there, an installed package from its own copy (``fusionvo.utils.cli.CONF_DIR``). Everything else
is in pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithConf(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):  # an editable install reads the checkout's conf/
            return
        target = Path(self.build_lib) / "fusionvo" / "conf"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(Path(__file__).parent / "conf", target, ignore=shutil.ignore_patterns("__pycache__"))


setup(cmdclass={"build_py": BuildPyWithConf})
