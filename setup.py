"""setuptools' build step plus the cell's defaults: `config/` and `fmus/` copied into the `twin` package.

The repository keeps both folders at its top level, where a plant engineer looks for them; a wheel carries
copies as `twin/_defaults/config` and `twin/_defaults/fmus` (twin/defaults.py finds them). An editable install
copies nothing: it keeps reading the checkout's folders, so an edit there is seen at once.
"""

from __future__ import annotations

import runpy
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
# What ships and what never does, from twin/defaults.py (read as a file: the package itself is not imported):
# the top-level folders, and the names skipped (caches, compiled FMUs, certificates and keys), which
# `finishing-cell config export` skips too.
_DEFAULTS = runpy.run_path(str(HERE / "twin" / "defaults.py"))
DEFAULTS: tuple[str, ...] = tuple(_DEFAULTS["DEFAULT_FOLDERS"])
SKIP = shutil.ignore_patterns(*_DEFAULTS["NEVER_SHIPPED"])
TARGET = Path("twin", "_defaults")


class BuildPyWithDefaults(build_py):
    """`build_py`, then `config/` and `fmus/` into `<build_lib>/twin/_defaults/` (not for editable installs)."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        for name in DEFAULTS:
            src = HERE / name
            if not src.is_dir():
                raise FileNotFoundError(f"{src}: the package's defaults are missing (MANIFEST.in grafts {name}/)")
            dst = Path(self.build_lib) / TARGET / name
            shutil.rmtree(dst, ignore_errors=True)
            shutil.copytree(src, dst, ignore=SKIP)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:  # type: ignore[override]
        outputs = super().get_outputs(include_bytecode)
        if self.editable_mode:
            return outputs
        root = Path(self.build_lib) / TARGET
        return outputs + sorted(str(p) for p in root.rglob("*") if p.is_file())


setup(cmdclass={"build_py": BuildPyWithDefaults})
