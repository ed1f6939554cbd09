"""Headless Chromium driven over the DevTools protocol, for the browser tests (no Selenium, no driver).

`Browser.launch()` starts Debian's `chromium` on a private profile with remote debugging on a free
loopback port; `page` is its first tab. Every request the page makes is recorded (`requests`), and
host names other than 127.0.0.1 and localhost resolve to nothing, so a page that reaches for the
internet fails visibly instead of silently working on a connected machine.
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websocket
from PIL import Image

INSTALL_HINT = "apt-get install chromium (Debian's package; the tests drive it over the DevTools protocol)"
_LISTENING = re.compile(r"DevTools listening on (ws://\S+)")


def chromium_path() -> str | None:
    """The Chromium executable on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


class CDPError(RuntimeError):
    """A DevTools command answered with an error, or a wait ran out."""


class Page:
    """One tab: commands, recorded events, and a few user-level helpers."""

    def __init__(self, ws_url: str) -> None:
        self._ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self._next_id = 0
        self.events: list[dict[str, Any]] = []
        for domain in ("Page", "Runtime", "Network", "DOM"):
            self.send(f"{domain}.enable")

    def send(self, method: str, **params: Any) -> dict[str, Any]:
        """Send one command and return its result (events that arrive meanwhile are recorded)."""
        self._next_id += 1
        call_id = self._next_id
        self._ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        while True:
            message = json.loads(self._ws.recv())
            if message.get("id") == call_id:
                if "error" in message:
                    raise CDPError(f"{method}: {message['error']}")
                return message.get("result", {})
            if "method" in message:
                self.events.append(message)

    @property
    def requests(self) -> list[str]:
        """URLs of every request the page has sent so far."""
        return [
            e["params"]["request"]["url"] for e in self.events if e["method"] == "Network.requestWillBeSent"
        ]

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression (awaited when it is a promise)."""
        out = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in out:
            raise CDPError(f"{expression}: {out['exceptionDetails']}")
        return out["result"].get("value")

    def navigate(self, url: str) -> None:
        """Open `url` and wait for its load event."""
        self.events.clear()
        self.send("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'")

    def wait_for(self, expression: str, timeout_s: float = 20.0) -> Any:
        """Poll `expression` until it is truthy; returns its value."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.05)
        raise CDPError(f"timed out after {timeout_s} s waiting for {expression}")

    def set_files(self, selector: str, paths: list[Path]) -> None:
        """Choose `paths` in the file input at `selector`, as a user picking them would."""
        root = self.send("DOM.getDocument")["root"]["nodeId"]
        node = self.send("DOM.querySelector", nodeId=root, selector=selector)["nodeId"]
        self.send("DOM.setFileInputFiles", nodeId=node, files=[str(p) for p in paths])

    def screenshot(self) -> np.ndarray:
        """The viewport as an [H x W x 3] uint8 array."""
        data = self.send("Page.captureScreenshot", format="png")["data"]
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))

    def close(self) -> None:
        self._ws.close()


class Browser:
    """A headless Chromium process and its first page."""

    def __init__(self, process: subprocess.Popen, profile: Path, page: Page) -> None:
        self.process = process
        self.profile = profile
        self.page = page

    @classmethod
    def launch(
        cls, executable: str, width: int = 1280, height: int = 800, timeout_s: float = 30.0
    ) -> Browser:
        profile = Path(tempfile.mkdtemp(prefix="placerec-chromium-"))
        cmd = [
            executable,
            "--headless=new",
            "--no-sandbox",  # CI and these machines run as root
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--force-device-scale-factor=1",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
            f"--window-size={width},{height}",
            f"--user-data-dir={profile}",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
            "about:blank",
        ]
        process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout_s
        browser_ws = None
        assert process.stderr is not None
        while browser_ws is None:
            line = process.stderr.readline()
            if not line and process.poll() is not None:
                raise CDPError(f"chromium exited with {process.returncode}")
            if m := _LISTENING.search(line):
                browser_ws = m.group(1)
            if time.monotonic() > deadline:
                process.kill()
                raise CDPError("chromium did not open its DevTools port in time")
        # Drained for the browser's lifetime, so a chatty Chromium never blocks on a full pipe.
        threading.Thread(target=process.stderr.read, daemon=True).start()
        http_base = "http://" + browser_ws.split("/")[2]
        tabs = httpx.get(f"{http_base}/json/list", timeout=10).json()
        page_ws = next(t["webSocketDebuggerUrl"] for t in tabs if t["type"] == "page")
        return cls(process, profile, Page(page_ws))

    def close(self) -> None:
        self.page.close()
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        shutil.rmtree(self.profile, ignore_errors=True)
