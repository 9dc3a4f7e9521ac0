"""Where the project keeps generated files (one rule for every package)."""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$MBAPPE_CACHE_DIR``, else ``$XDG_CACHE_HOME/mbappe``, else ``~/.cache/mbappe``."""
    env = os.environ.get("MBAPPE_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "mbappe"
