"""Where the shipped defaults live: the checkout's top-level folders, else their copies inside the wheel.

`config/` (the default cell: cell, robot, plant, fmus, shoes, plans) and `fmus/` (the FMU sources and their
build files) stay at the top of the repository. A wheel carries copies as `twin/_defaults/config` and
`twin/_defaults/fmus` (setup.py's build step). A checkout, or an editable install of it, uses the top-level
folders, so an edit there is seen at once.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path

__all__ = ["DEFAULT_FOLDERS", "NEVER_SHIPPED", "shipped_dir", "shipped_files"]

_PACKAGE = Path(__file__).resolve().parent
_PACKAGED = _PACKAGE / "_defaults"
_CHECKOUT = _PACKAGE.parent

# Each shipped folder and a file it always holds: a folder of that name that lacks it (another
# distribution's `config/` beside `twin` in site-packages, say) is not ours.
DEFAULT_FOLDERS: dict[str, str] = {"config": "cell.toml", "fmus": "common/cosim.h"}

# Names never shipped or exported (setup.py's build step skips the same): caches, build products, hidden
# files, and a developer's certificates and keys.
NEVER_SHIPPED: tuple[str, ...] = ("__pycache__", "*.py[cod]", "build", "*.fmu", "*.so", "*.o", "certs", "*.pem",
                                  "*.key", ".*")


def shipped_dir(name: str) -> Path:
    """The shipped `name` folder (`config` or `fmus`): the checkout's when `twin` sits in one, else the wheel's.

    With neither, the checkout's path (unless the wheel has the folder), for the loader's "file not found".
    """
    marker = DEFAULT_FOLDERS[name]
    checkout = _CHECKOUT / name
    if (checkout / marker).is_file():
        return checkout
    packaged = _PACKAGED / name
    return packaged if packaged.is_dir() else checkout


def shipped_files(name: str) -> list[Path]:
    """The files of the shipped `name` folder, relative to it, sorted; NEVER_SHIPPED names left out."""
    root = shipped_dir(name)
    return sorted(
        p.relative_to(root)
        for p in root.rglob("*")
        if p.is_file() and not any(fnmatch.fnmatch(part, pat) for part in p.relative_to(root).parts
                                   for pat in NEVER_SHIPPED)
    )
