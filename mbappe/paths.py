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


def writable_dir(path, what: str = "output", create: bool = True) -> Path:
    """``path`` as a folder this process can write into (created when ``create``), else
    InputFileError naming it. Called before any work, so a bad output path fails at once.
    With ``create=False`` nothing is made: the nearest existing folder must be writable."""
    import tempfile

    from mbappe.errors import InputFileError

    folder = Path(path).expanduser()
    if not create:
        problem = _creation_problem(folder)
        if problem:
            raise InputFileError(folder, f"cannot write the {what} folder ({problem})")
        return folder
    if folder.exists() and not folder.is_dir():
        raise InputFileError(folder, f"the {what} folder is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise InputFileError(folder, f"cannot write the {what} folder ({exc.strerror or exc})") from None
    return folder


def writable_file(path, what: str = "output", suffixes: tuple[str, ...] | None = None) -> Path:
    """``path`` as a file this process can create (nothing is made), else InputFileError naming it."""
    from mbappe.errors import InputFileError

    file = Path(path).expanduser()
    if file.is_dir():
        raise InputFileError(file, f"the {what} file is a folder")
    if suffixes is not None and file.suffix.lower().lstrip(".") not in suffixes:
        raise InputFileError(file, f"unsupported {what} file type '{file.suffix}' "
                                   f"(use one of: {', '.join('.' + s for s in suffixes)})")
    problem = _creation_problem(file.parent)
    if problem:
        raise InputFileError(file, f"cannot write the {what} file ({problem})")
    return file


def _creation_problem(folder: Path) -> str | None:
    """Why ``folder`` could not be used or created, judged from its nearest existing ancestor."""
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe}: permission denied"
    return None
