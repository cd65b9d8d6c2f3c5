"""Where the package's shared files are: msg/, srv/, action/, config/ and bags/.

Three layouts, tried in order: a pip install (copied into ``_share/`` by setup.py), a
ROS 2 install (the package's share directory, found by ament_index), and a source tree
or editable install (the repository root above this package).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

PACKAGE = "motion_primitives_ros"


@lru_cache(maxsize=None)
def share_dir() -> Path:
    """The folder holding msg/, srv/, action/, config/ and bags/."""
    here = Path(__file__).resolve().parent
    candidates = [here / "_share"]
    try:  # under ROS 2; absent elsewhere
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            candidates.append(Path(get_package_share_directory(PACKAGE)))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    candidates.append(here.parent)
    for candidate in candidates:
        if (candidate / "msg").is_dir():
            return candidate
    raise FileNotFoundError(
        f"{PACKAGE}: no msg/ folder in any of {[str(c) for c in candidates]}; reinstall the package"
    )


def interface_files(kind: str) -> list[Path]:
    """The .msg, .srv or .action files of this package, sorted by name."""
    if kind not in ("msg", "srv", "action"):
        raise ValueError(f"kind: {kind!r} is not 'msg', 'srv' or 'action'")
    return sorted((share_dir() / kind).glob(f"*.{kind}"))


def config_dir() -> Path:
    return share_dir() / "config"


def bags_dir() -> Path:
    return share_dir() / "bags"
