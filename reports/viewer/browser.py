"""Headless Chromium checks of the viewer pages (the browser test and the screenshots in docs).

``selftest(page)`` loads ``page#selftest`` with ``--dump-dom``; the page's script then draws every
frame and writes a JSON verdict into ``<pre id="selftest">`` (``ok``, ``frames``, ``drawn``,
``ticks``, ``nonblank`` per canvas, ``rows`` for the index, ``errors``: every uncaught error,
a syntax error in the script included, since the error handler is inline in the page)."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def chromium_binary() -> str | None:
    override = os.environ.get("MBAPPE_CHROMIUM")
    if override:
        return override if shutil.which(override) else None
    return next((shutil.which(name) for name in CANDIDATES if shutil.which(name)), None)


def _base_args(binary: str, profile: str) -> list[str]:
    # a fresh profile per call: two chromiums sharing one would hand the page to the first
    args = [binary, "--headless", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
            "--hide-scrollbars", "--allow-file-access-from-files", f"--user-data-dir={profile}"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        args.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox
    return args


def selftest(page: str | Path, binary: str | None = None, timeout: float = 90.0,
             hash_: str = "selftest") -> dict:
    binary = binary or chromium_binary()
    if binary is None:
        raise FileNotFoundError("no chromium binary on PATH")
    url = Path(page).resolve().as_uri() + "#" + hash_
    with tempfile.TemporaryDirectory(prefix="mbappe-chromium-") as profile:
        command = [*_base_args(binary, profile), "--virtual-time-budget=20000", "--dump-dom", url]
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    match = re.search(r'<pre id="selftest">(.*?)</pre>', proc.stdout, re.S)
    if not match:
        return {"ok": False, "errors": [f"no selftest element in the DOM (chromium rc {proc.returncode}): "
                                        f"{proc.stderr[-500:]}"]}
    try:
        return json.loads(html.unescape(match.group(1)))
    except json.JSONDecodeError:
        return {"ok": False, "errors": [f"selftest is not JSON: {match.group(1)[:300]}"]}


def screenshot(page: str | Path, png: str | Path, size: tuple[int, int] = (1400, 1000), hash_: str = "",
               binary: str | None = None, timeout: float = 90.0) -> Path:
    binary = binary or chromium_binary()
    if binary is None:
        raise FileNotFoundError("no chromium binary on PATH")
    url = Path(page).resolve().as_uri() + (f"#{hash_}" if hash_ else "")
    png = Path(png).resolve()
    with tempfile.TemporaryDirectory(prefix="mbappe-chromium-") as profile:
        subprocess.run([*_base_args(binary, profile), "--virtual-time-budget=5000",
                        f"--window-size={size[0]},{size[1]}", f"--screenshot={png}", url],
                       capture_output=True, text=True, timeout=timeout, check=True)
    return png
