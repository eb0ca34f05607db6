"""A headless Chromium driven over the DevTools protocol (Debian's chromium, no driver): open
a page, evaluate JavaScript in it, wait for a condition. Loopback only."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any

from websockets.sync.client import connect


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """One headless browser with one page; ``js`` returns the value of an expression."""

    def __init__(self, profile: Path):
        self.proc = subprocess.Popen(
            [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
             f"--user-data-dir={profile}", "--window-size=1400,1000", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        port = None
        deadline = time.monotonic() + 60
        while port is None and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            match = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            port = int(match.group(1)) if match else None
        if port is None:
            self.close()
            raise RuntimeError("chromium did not open its DevTools port")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
            page = next(t for t in json.load(r) if t["type"] == "page")
        self.ws = connect(page["webSocketDebuggerUrl"], max_size=2**26, open_timeout=30).__enter__()
        self._id = 0

    def send(self, method: str, **params: Any) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv(timeout=120))
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def open(self, url: str) -> None:
        self.send("Page.navigate", url=url)
        self.wait("document.readyState === 'complete'", "the page loads")

    def js(self, expression: str) -> Any:
        result = self.send("Runtime.evaluate", expression=expression, awaitPromise=True,
                           returnByValue=True)  # fmt: skip
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait(self, expression: str, what: str, timeout_s: float = 300.0) -> Any:
        """Poll ``expression`` until it is truthy; fail naming ``what``. Generous deadline."""
        end = time.monotonic() + timeout_s
        while True:
            value = self.js(expression)
            if value:
                return value
            if time.monotonic() > end:
                raise AssertionError(f"{what}: not within {timeout_s:.0f} s")
            time.sleep(0.1)

    def screenshot(self, path: Path) -> Path:
        import base64

        path.write_bytes(base64.b64decode(self.send("Page.captureScreenshot")["data"]))
        return path

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:
            pass
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class OperatorPage:
    """The operator's page of `cell serve --web`, driven as a person would through ``browser``."""

    def __init__(self, browser: Browser, url: str):
        self.b, self.url = browser, url

    def open(self, attempts: int = 600) -> None:
        """Open the page, retrying while the server starts (imports and warm-up)."""
        for _ in range(attempts):
            try:
                self.b.open(self.url)
                if self.b.js("document.getElementById('state') !== null"):
                    break
            except (RuntimeError, OSError):
                time.sleep(0.2)
        self.b.wait("document.body.dataset.state !== undefined", "the page shows the state", 120)

    def sign_in(self, name: str, password: str) -> None:
        self.b.js(f"""(() => {{ const f = document.getElementById('login');
            f.name.value = {name!r}; f.password.value = {password!r};
            document.getElementById('login-button').click(); }})()""")
        self.b.wait(f"document.getElementById('whoami').textContent.startsWith({name!r})",
                    f"{name} signed in")  # fmt: skip

    def sign_out(self) -> None:
        self.b.js("document.getElementById('logout').click()")
        self.b.wait("document.getElementById('whoami').textContent === 'not signed in'", "out")

    def click(self, command: str) -> None:
        self.b.wait(f"!document.getElementById('cmd-{command}').disabled", f"{command} enabled",
                    120)  # fmt: skip
        self.b.js(f"document.getElementById('cmd-{command}').click()")

    def wait_state(self, state: str, timeout_s: float = 300) -> None:
        self.b.wait(f"document.body.dataset.state === {state!r}", f"state {state}", timeout_s)

    def store_job(self, recipe: str, quantity: int) -> None:
        self.b.js("document.body.dataset.lastStatus = ''")
        self.b.js(f"""(() => {{ const f = document.getElementById('job');
            f.recipe.value = {recipe!r}; f.quantity.value = {quantity};
            document.getElementById('store-job').click(); }})()""")
        self.b.wait("document.body.dataset.lastStatus === '200'", f"job {recipe} stored")

    def start_job(self, recipe: str, quantity: int) -> None:
        """Store a job, Reset to Idle and Start it, as an operator does from Stopped or
        Complete."""
        self.store_job(recipe, quantity)
        self.click("Reset")
        self.wait_state("Idle")
        self.click("Start")

    def produced_at_least(self, n: int) -> None:
        self.b.wait(f"Number(document.body.dataset.produced) >= {n}", f"{n} parts")
