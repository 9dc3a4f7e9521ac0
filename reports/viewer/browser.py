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


class Browser:
    """A scripted headless Chromium over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
    no port, no websocket library), for what ``--dump-dom`` cannot do: real key presses (trusted
    events, which move a focused slider), resizing the window, reading state back after each step.

        with Browser(size=(1280, 900)) as b:
            b.open(page, "t=10")
            b.key("ArrowRight")
            b.eval("VIEWER.tick")
    """

    def __init__(self, size: tuple[int, int] = (1400, 1000), binary: str | None = None,
                 timeout: float = 60.0):
        self.binary = binary or chromium_binary()
        if self.binary is None:
            raise FileNotFoundError("no chromium binary on PATH")
        self.size, self.timeout, self._id, self._buffer = size, timeout, 0, b""

    def __enter__(self) -> Browser:
        self._profile = tempfile.TemporaryDirectory(prefix="mbappe-chromium-")
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def child_fds():  # chromium reads commands on fd 3 and writes replies on fd 4
            read, write = os.dup(to_chrome_r), os.dup(from_chrome_w)  # above 4: no clash
            os.dup2(read, 3)
            os.dup2(write, 4)

        args = [*_base_args(self.binary, self._profile.name), "--remote-debugging-pipe",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--window-size={self.size[0]},{self.size[1]}", "about:blank"]
        # close_fds=False: the pipes' own ends are close-on-exec; only the dup2 copies (3, 4) pass
        self._proc = subprocess.Popen(args, close_fds=False, preexec_fn=child_fds,  # noqa: PLW1509
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        targets = self._send("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self._session = self._send("Target.attachToTarget", targetId=page["targetId"],
                                   flatten=True)["sessionId"]
        self.send("Page.enable")
        self.send("Runtime.enable")
        self.resize(*self.size)
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._send("Browser.close")
        except Exception:  # noqa: BLE001 - it is going away either way
            pass
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        for fd in (self._to_chrome, self._from_chrome):
            os.close(fd)
        self._profile.cleanup()

    def _send(self, method: str, session: str | None = None, **params) -> dict:
        import select
        import time

        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_chrome], [], [], left)[0]:
                raise TimeoutError(f"chromium did not answer {method} in {self.timeout} s")
            chunk = os.read(self._from_chrome, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium exited (rc {self._proc.poll()}) during {method}")
            self._buffer += chunk

    def send(self, method: str, **params) -> dict:
        return self._send(method, self._session, **params)

    def resize(self, width: int, height: int) -> None:
        self.send("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                  mobile=False)

    def eval(self, expression: str):
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails'].get('exception', result)}")
        return result["result"].get("value")

    def open(self, page: str | Path, hash_: str = "",
             wait: str = "window.VIEWER || window.INDEX_VIEW") -> None:
        import time

        url = Path(page).resolve().as_uri() + (f"#{hash_}" if hash_ else "")
        self.send("Page.navigate", url=url)
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            try:
                if self.eval(f"document.readyState === 'complete' && !!({wait})"):
                    return
            except RuntimeError:
                pass
            time.sleep(0.05)
        raise TimeoutError(f"{url} did not load")

    def key(self, key: str, code: str | None = None) -> None:
        """A real key press (trusted: a focused slider moves as it would under the user's finger)."""
        codes = {"ArrowRight": 39, "ArrowLeft": 37, " ": 32, "Home": 36, "End": 35}
        common = {"key": key, "code": code or ("Space" if key == " " else key),
                  "windowsVirtualKeyCode": codes.get(key, 0), "nativeVirtualKeyCode": codes.get(key, 0)}
        self.send("Input.dispatchKeyEvent", type="rawKeyDown", **common)
        if key == " ":
            self.send("Input.dispatchKeyEvent", type="char", text=" ", **common)
        self.send("Input.dispatchKeyEvent", type="keyUp", **common)

    def click(self, x: float, y: float) -> None:
        """A real left click at (x, y) CSS pixels of the viewport (scroll the target into view first)."""
        for kind in ("mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def screenshot(self, png: str | Path, full_page: bool = False) -> Path:
        import base64

        params = {"format": "png"}
        if full_page:
            metrics = self.send("Page.getLayoutMetrics")["cssContentSize"]
            params["clip"] = {"x": 0, "y": 0, "width": metrics["width"], "height": metrics["height"],
                              "scale": 1}
            params["captureBeyondViewport"] = True
        data = self.send("Page.captureScreenshot", **params)["data"]
        png = Path(png)
        png.write_bytes(base64.b64decode(data))
        return png
