"""Point the ros-jazzy-* wheels' CMake exports at this interpreter's headers.

The wheels were built in a manylinux image, and their exported targets name
that image's Python include directory (/opt/python/cp311-cp311/... for the
CPython 3.11 wheels, cp312-cp312 for 3.12's), which does
not exist here; CMake refuses any target whose include directory is missing.
This rewrites those paths inside the virtual environment only. It is
idempotent: a second run finds nothing to change.
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

_TAG = f"cp{sys.version_info.major}{sys.version_info.minor}"
_VERSION = f"python{sys.version_info.major}.{sys.version_info.minor}"
BUILD_MACHINE_PREFIX = f"/opt/python/{_TAG}-{_TAG}"  # the wheels of this interpreter's version


def replacements() -> dict[str, str]:
    build_include = f"{BUILD_MACHINE_PREFIX}/include/{_VERSION}"
    build_numpy = f"{BUILD_MACHINE_PREFIX}/lib/{_VERSION}/site-packages/numpy/_core/include"
    return {
        build_numpy: numpy.get_include(),
        build_include: sysconfig.get_paths()["include"],
    }


def fix_tree(prefix: Path) -> list[Path]:
    """Rewrite every CMake file under ``prefix/share``; return the changed ones."""
    changed = []
    subs = replacements()
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        if BUILD_MACHINE_PREFIX not in text:
            continue
        for old, new in subs.items():
            text = text.replace(old, new)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
        changed.append(path)
    return changed


def main() -> int:
    prefix = Path(sys.prefix)
    if prefix == Path(sys.base_prefix):
        print("fix_ros_wheel_cmake: run this with the virtual environment's python", file=sys.stderr)
        return 2
    changed = fix_tree(prefix)
    if changed:
        print(f"fix_ros_wheel_cmake: rewrote the Python include path in {len(changed)} CMake files")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
