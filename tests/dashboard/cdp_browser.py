"""Headless Chromium driven over the Chrome DevTools Protocol (a websocket; no chromedriver).

``Browser(url)`` starts Debian's ``chromium`` in its own process group with a fresh profile and
opens ``url``; ``wait_js(expr)`` waits in the page (a promise polled by the page itself) until a
JavaScript expression is true; ``screenshot()`` returns PNG bytes.  ``close()`` kills it.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import urllib.request

from websockets.sync.client import connect

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         # WebGL without a GPU: the software rasterizer (Chromium no longer falls back to it alone)
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--window-size=1400,900", "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0"]


def chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    def __init__(self, url: str, timeout: float = 60.0):
        binary = chromium_binary()
        if binary is None:
            raise RuntimeError("no chromium binary")
        self.profile = tempfile.mkdtemp(prefix="a3cqp-chromium-")
        self.proc = subprocess.Popen([binary, *FLAGS, f"--user-data-dir={self.profile}", url],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        self.stderr: list[str] = []
        found = threading.Event()
        self.port = None

        def read() -> None:
            for raw in self.proc.stderr:
                line = raw.decode(errors="replace")
                self.stderr.append(line)
                m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
                if m:
                    self.port = int(m.group(1))
                    found.set()

        threading.Thread(target=read, daemon=True).start()
        if not found.wait(timeout):
            self.close()
            raise RuntimeError("chromium did not start its DevTools server:\n" + "".join(self.stderr))
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=timeout) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=64 << 20, open_timeout=timeout)
        self._id = 0
        self.call("Page.enable")
        self.call("Runtime.enable")

    def call(self, method: str, timeout: float = 60.0, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=timeout))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def eval(self, expression: str, timeout: float = 60.0):
        res = self.call("Runtime.evaluate", timeout=max(timeout + 5, 30.0), expression=expression,
                        awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in res:
            raise RuntimeError(f"JS error: {res['exceptionDetails']}")
        return res["result"].get("value")

    def wait_js(self, condition: str, timeout: float = 30.0, what: str = "") -> None:
        """Wait until ``condition`` (a JS expression) is truthy, checked by the page every 100 ms."""
        deadline = time.monotonic() + timeout
        ok = False
        while not ok and time.monotonic() < deadline:
            ms = int((deadline - time.monotonic()) * 1000)
            try:
                ok = self.eval(
                    "new Promise(resolve => { const t0 = Date.now(); const f = () => {"
                    f" let v = false; try {{ v = !!({condition}); }} catch (e) {{}}"
                    f" if (v) resolve(true); else if (Date.now() - t0 > {ms}) resolve(false);"
                    " else setTimeout(f, 100); }; f(); })", timeout=timeout)
            except RuntimeError as exc:  # the page (re)loaded under the promise: ask again
                if "context" not in str(exc) and "navigated" not in str(exc):
                    raise
        if not ok:
            text = self.eval("(document.getElementById('root') || document.body).innerText.slice(0, 3000)")
            raise AssertionError(f"timed out after {timeout} s waiting for {what or condition}; "
                                 f"page text:\n{text}")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def click_text(self, label: str, selector: str = "button, [role=tab]") -> bool:
        """A real mouse click (pressed + released) at the centre of the enabled element whose text
        is ``label``; False when there is none."""
        rect = self.eval(
            f"(() => {{ const e = Array.from(document.querySelectorAll({json.dumps(selector)})).find("
            f"x => x.textContent.trim() === {json.dumps(label)} && !x.disabled);"
            " if (!e) return null; e.scrollIntoView({block: 'center'}); const r = e.getBoundingClientRect();"
            " return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        if not rect:
            return False
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=rect[0], y=rect[1], button="left",
                      clickCount=1)
        return True

    def press(self, key: str, code: str, key_code: int) -> None:
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, code=code,
                      windowsVirtualKeyCode=key_code, nativeVirtualKeyCode=key_code)

    def close(self) -> None:
        try:
            if getattr(self, "ws", None) is not None:
                self.ws.close()
        except Exception:  # noqa: BLE001
            pass
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)
        shutil.rmtree(self.profile, ignore_errors=True)
