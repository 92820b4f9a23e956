"""Build hook only (the project is described in ``pyproject.toml``).

A wheel must carry the bundled data: ``build_py`` copies ``data/`` and ``assets_spec/`` into
``augkit/_bundled/`` of the build tree, which is where :mod:`augkit.resources` looks when
augkit is not imported from a checkout. An editable install reads the checkout instead.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

BUNDLED = ("data", "assets_spec")


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        here = Path(__file__).resolve().parent
        dest = Path(self.build_lib) / "augkit" / "_bundled"
        for name in BUNDLED:
            shutil.copytree(
                here / name,
                dest / name,
                dirs_exist_ok=True,
                ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"),
            )


setup(cmdclass={"build_py": BuildPyWithData})
