"""Build hook: the bundled problem files (``problems/``) go into the wheel as ``cdmp/_problems``.

Everything else about the package is in pyproject.toml. ``cdmp problems`` (cdmp.app.bundled)
reads them there, or from ``problems/`` in a source checkout / editable install.
"""

import pathlib
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildWithProblems(build_py):
    def run(self):
        super().run()
        src = pathlib.Path(__file__).resolve().parent / "problems"
        dest = pathlib.Path(self.build_lib) / "cdmp" / "_problems"
        dest.mkdir(parents=True, exist_ok=True)
        for f in sorted(src.glob("*.toml")) + [src / "README.md"]:
            shutil.copyfile(f, dest / f.name)


setup(cmdclass={"build_py": BuildWithProblems})
