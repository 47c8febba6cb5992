"""Version stamp written into every file the suture stage produces."""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path


@functools.cache
def isur_version() -> str:
    try:
        return metadata.version("isur")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@functools.cache
def git_describe() -> str | None:
    """``git describe`` of the source tree, or None outside a git checkout."""
    root = Path(__file__).resolve().parents[1]
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"], cwd=root, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None
