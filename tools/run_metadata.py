"""The ``run`` metadata record of a log: what ran (scenario, seed, overrides), with which code."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

PACKAGES = ("wheelleg", "numpy", "piqp", "python-can", "mcap", "zstandard", "pymunk", "cantools")
"""The distributions whose versions a log records."""


def package_version(dist: str) -> str:
    """The installed version of distribution `dist`, or ``unknown``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def git_revision(repo: str | Path | None = None) -> str:
    """``git rev-parse HEAD`` (+ ``-dirty`` if the tree has changes), or ``unknown``."""
    import subprocess

    cwd = Path(repo) if repo is not None else Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=cwd, capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd, capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def run_metadata(
    scenario: str,
    seed: int,
    overrides: Sequence[str] = (),
    clock_source: str = "sim",
    extra: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """The ``run`` metadata record: every value is text (mcap metadata is str -> str)."""
    import platform

    versions = {"python": platform.python_version(), **{p: package_version(p) for p in PACKAGES}}
    out = {
        "scenario": scenario,
        "seed": str(int(seed)),
        "overrides": json.dumps(list(overrides)),
        "versions": json.dumps(versions),
        "git_revision": git_revision(),
        "clock_source": clock_source,
    }
    out.update(extra or {})
    return out
