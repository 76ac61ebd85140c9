"""The user's cache directory for compiled loops and simplified model expressions.

``$TWINROTOR_CACHE`` if set, else ``$XDG_CACHE_HOME/twinrotor`` or ``~/.cache/twinrotor``.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir() -> Path:
    """The build cache directory (created if needed)."""
    env = os.environ.get("TWINROTOR_CACHE")
    if env:
        root = Path(env)
    else:
        root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "twinrotor"
    root.mkdir(parents=True, exist_ok=True)
    return root
