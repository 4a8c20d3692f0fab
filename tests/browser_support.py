"""Headless Chromium (Debian's package, /usr/bin/chromium) driven over the DevTools
protocol with aiohttp's WebSocket client: open a page, evaluate JavaScript in it, take a
screenshot. No browser is downloaded; where chromium is missing, `ensure_chromium()`
installs Debian's with apt-get when it can (root, apt present) and otherwise says why.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync",
                  "--remote-debugging-port=0", "--window-size=1400,900")


def ensure_chromium() -> tuple[str | None, str]:
    """(path, "") of a chromium, installing Debian's package if need be; (None, why)."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path, ""
    if shutil.which("apt-get") is None:
        return None, "chromium is not installed and there is no apt-get to install it"
    if os.geteuid() != 0:
        return None, "chromium is not installed and apt-get needs root (apt-get install chromium)"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for argv in (["apt-get", "install", "-y", "chromium"],
                 ["sh", "-c", "apt-get update && apt-get install -y chromium"]):
        done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900,
                              check=False)
        path = shutil.which("chromium")
        if done.returncode == 0 and path:
            return path, ""
    return None, f"apt-get install chromium failed: {done.stderr.strip()[-300:]}"


class Browser:
    """One headless Chromium with a fresh profile; `with Browser(path) as b: ...`."""

    def __init__(self, path: str) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="fw-chromium-")
        self.proc = subprocess.Popen(
            [path, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile.name}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)  # its helpers (renderer, GPU, crash handler) with it
        port_file = Path(self._profile.name) / "DevToolsActivePort"
        deadline = time.monotonic() + 30.0
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        self.port = int(port_file.read_text().splitlines()[0])
        self._loop = asyncio.new_event_loop()
        self._ws: Any = None
        self._http: Any = None
        self._next_id = 0

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _run(self, coro: Any) -> Any:
        return self._loop.run_until_complete(coro)

    async def _attach(self) -> None:
        import aiohttp

        self._http = aiohttp.ClientSession()
        async with self._http.get(f"http://127.0.0.1:{self.port}/json/list") as resp:
            pages = [t for t in await resp.json() if t.get("type") == "page"]
        self._ws = await self._http.ws_connect(pages[0]["webSocketDebuggerUrl"],
                                               max_msg_size=0)

    async def _call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        ident = self._next_id
        await self._ws.send_str(json.dumps({"id": ident, "method": method, "params": params}))
        while True:
            msg = json.loads((await self._ws.receive(timeout=30.0)).data)
            if msg.get("id") == ident:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        if self._ws is None:
            self._run(self._attach())
        return self._run(self._call(method, **params))

    def open(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str) -> Any:
        """The JSON value of a JavaScript expression in the page."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self, path: Path) -> None:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))

    def close(self) -> None:
        if self._ws is not None:
            self._run(self._ws.close())
        if self._http is not None:
            self._run(self._http.close())
        if hasattr(self, "_loop"):
            self._loop.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._end_helpers()
        self._profile.cleanup()

    def _end_helpers(self, timeout_s: float = 10.0) -> None:
        """Kill what is left of Chromium's process group and wait until it is gone: a
        helper still writing into the profile made its removal fail ("Directory not
        empty") once, on a slow hour of this host."""
        deadline = time.monotonic() + timeout_s
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
            while time.monotonic() < deadline:
                os.killpg(self.proc.pid, 0)  # ProcessLookupError once none is left
                time.sleep(0.05)
