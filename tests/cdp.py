"""Headless Chromium driven over the DevTools protocol, for browser tests with real clicks.

:class:`Browser` starts Chromium with ``--remote-debugging-pipe`` (the protocol on file
descriptors 3 and 4, NUL-separated JSON: no WebSocket library needed), opens one page and
offers what a test needs: evaluate JavaScript, wait for a condition, click an element (a
real mouse press and release at its centre, ``Input.dispatchMouseEvent``), type text into a
field (focus by a click, then ``Input.insertText``), and take a screenshot.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from tests.chromium import FLAGS, find_chromium


def _high(fds: tuple[int, int]) -> tuple[int, int]:
    """The pipe's ends moved above fd 10 (bash's ``3<&N 4>&M`` must not clobber them)."""
    out = tuple(fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in fds)
    for fd in fds:
        os.close(fd)
    return out[0], out[1]


class BrowserError(RuntimeError):
    """The browser said no, died, or a wait ran out."""


class Browser:
    """One headless Chromium with one page."""

    def __init__(self, window: tuple[int, int] = (1400, 900)) -> None:
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        self._profile = tempfile.TemporaryDirectory(prefix="cobra-cdp-")
        to_r, self._to_w = _high(os.pipe())  # we write commands, chromium reads them on fd 3
        self._from_r, from_w = _high(os.pipe())  # chromium writes answers on fd 4
        flags = [f for f in FLAGS if not f.startswith(("--enable-logging", "--v="))]
        args = [*flags, f"--user-data-dir={self._profile.name}", "--remote-debugging-pipe",
                f"--window-size={window[0]},{window[1]}", "about:blank"]  # fmt: skip
        self.proc = subprocess.Popen(
            ["bash", "-c", f'exec "$0" "$@" 3<&{to_r} 4>&{from_w}', exe, *args],
            pass_fds=(to_r, from_w),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=open(Path(self._profile.name) / "stderr.log", "wb"),  # noqa: SIM115
        )
        os.close(to_r)
        os.close(from_w)
        self._next = 0
        self._lock = threading.Lock()
        self._answers: dict[int, dict[str, Any]] = {}
        self._cond = threading.Condition()
        self.console: list[str] = []
        threading.Thread(target=self._read, name="cdp-reader", daemon=True).start()
        target = self.send("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.send("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        self.send("Runtime.enable", session=True)
        self.send("Page.enable", session=True)

    # ---------------------------------------------------------------- protocol
    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_r, 65536)
            except OSError:
                chunk = b""
            if not chunk:
                with self._cond:
                    self._answers[-1] = {"error": {"message": "chromium closed the pipe"}}
                    self._cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                if "id" in msg:
                    with self._cond:
                        self._answers[msg["id"]] = msg
                        self._cond.notify_all()
                elif msg.get("method") == "Runtime.consoleAPICalled":
                    p = msg["params"]
                    self.console.append(" ".join(str(a.get("value", "")) for a in p["args"]))
                elif msg.get("method") == "Runtime.exceptionThrown":
                    d = msg["params"]["exceptionDetails"]
                    self.console.append(f"exception: {d.get('exception', {}).get('description')}")

    def send(self, method: str, session: bool = False, timeout: float = 20.0, **params: Any) -> Any:
        """One protocol command (on the page's session with ``session``); its result."""
        with self._lock:
            self._next += 1
            mid = self._next
            msg: dict[str, Any] = {"id": mid, "method": method, "params": params}
            if session:
                msg["sessionId"] = self.session
            try:
                os.write(self._to_w, json.dumps(msg).encode() + b"\0")
            except BrokenPipeError:
                raise BrowserError(f"{method}: chromium is gone: {self._stderr()}") from None
        end = time.monotonic() + timeout
        with self._cond:
            while mid not in self._answers and -1 not in self._answers:
                left = end - time.monotonic()
                if left <= 0:
                    raise BrowserError(f"{method}: no answer within {timeout:g} s")
                self._cond.wait(left)
            ans = self._answers.pop(mid, None) or self._answers[-1]
        if "error" in ans:
            raise BrowserError(f"{method}: {ans['error'].get('message')} {self._stderr()}")
        return ans.get("result", {})

    def _stderr(self) -> str:
        try:
            return (Path(self._profile.name) / "stderr.log").read_text()[-1500:]
        except OSError:
            return ""

    # ---------------------------------------------------------------- page
    def goto(self, url: str) -> None:
        """Load ``url`` and wait until its document is complete."""
        self.send("Page.navigate", session=True, url=url)
        self.wait("document.readyState === 'complete' && location.href !== 'about:blank'")

    def eval(self, js: str) -> Any:
        """The value of the JavaScript expression ``js`` (promises awaited)."""
        r = self.send(
            "Runtime.evaluate", session=True, expression=js, returnByValue=True,
            awaitPromise=True,
        )  # fmt: skip
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise BrowserError(f"{js[:80]}: {d.get('exception', {}).get('description', d)}")
        return r["result"].get("value")

    def wait(self, js: str, timeout: float = 20.0, every: float = 0.1) -> Any:
        """Wait until ``js`` is truthy; its value."""
        end = time.monotonic() + timeout
        last: Any = None
        while time.monotonic() < end:
            last = self.eval(js)
            if last:
                return last
            time.sleep(every)
        raise BrowserError(f"still false after {timeout:g} s: {js} (last {last!r})")

    def click_at(self, x: float, y: float) -> None:
        """A left mouse click at page pixel (x, y)."""
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", session=True, type=kind, x=x, y=y,
                      button="left" if kind != "mouseMoved" else "none",
                      clickCount=0 if kind == "mouseMoved" else 1)  # fmt: skip

    def centre(self, selector: str) -> tuple[float, float]:
        """The page pixel at the centre of the first element matching ``selector``."""
        js = ("(() => { const e = document.querySelector(" + json.dumps(selector) + ");"
              " if (!e) return null; e.scrollIntoView({block: 'center'});"
              " const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y +"
              " r.height / 2, r.width, r.height]; })()")  # fmt: skip
        box = self.eval(js)
        if not box or box[2] <= 0 or box[3] <= 0:
            raise BrowserError(f"nothing visible matches {selector!r}")
        return box[0], box[1]

    def click(self, selector: str, tries: int = 20, over: str | None = None) -> None:
        """Click the element ``selector`` where a person would: at its centre, once the
        element there is that one, or inside ``over`` (a page that moves under the mouse
        is waited for)."""
        sel = json.dumps(over or selector)
        for _ in range(tries):
            x, y = self.centre(selector)
            hit = self.eval(f"(() => {{ const e = document.elementFromPoint({x}, {y});"
                            f" const t = document.querySelector({sel});"
                            " return !!e && !!t && (e === t || t.contains(e)); })()")  # fmt: skip
            if hit:
                self.click_at(x, y)
                return
            time.sleep(0.1)
        raise BrowserError(f"{selector!r} stays covered or moves: not clicked")

    def type(self, selector: str, text: str) -> None:
        """Click into the field ``selector``, clear it and type ``text``."""
        self.click(selector)
        self.eval(f"document.querySelector({json.dumps(selector)}).select && "
                  f"document.querySelector({json.dumps(selector)}).select()")  # fmt: skip
        self.send("Input.insertText", session=True, text=text)

    def screenshot(self, path: Path) -> Path:
        """A PNG of the page as it is."""
        data = self.send("Page.captureScreenshot", session=True, format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """End the browser."""
        try:
            self.send("Browser.close", timeout=5.0)
        except BrowserError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._to_w, self._from_r):
            try:
                os.close(fd)
            except OSError:
                pass
        self._profile.cleanup()
