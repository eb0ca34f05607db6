"""Screenshots of the operator's page in each main state, for the README:

    python -m bench.page_screenshots [OUT_DIR]   (default docs/operator-page)

Starts `cell serve --web` on the simulated cell (loopback, a scratch folder), signs in an
operator in headless Chromium and captures Stopped, Execute, Held, Complete and Aborted."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.browser import Browser, OperatorPage, chromium
from cell.production.users import add_user


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def capture(out: Path) -> list[Path]:
    """Run the tour and write one PNG per state into ``out``."""
    if chromium() is None:
        raise SystemExit("chromium is not installed (Debian: apt-get install chromium)")
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="t2i-page-"))
    add_user(tmp / "users.yaml", "operator", "operator", "screenshot")
    web = _port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--endpoint",
         f"opc.tcp://127.0.0.1:{_port()}", "--web", f"127.0.0.1:{web}", "--users",
         str(tmp / "users.yaml"), "--seed", "4"],
        cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    browser = Browser(tmp / "profile")
    shots = []
    try:
        page = OperatorPage(browser, f"http://127.0.0.1:{web}/")
        page.open()
        page.sign_in("operator", "screenshot")
        page.wait_state("Stopped")
        shots.append(browser.screenshot(out / "stopped.png"))
        page.start_job("usb_c", 6)
        page.produced_at_least(2)
        page.wait_state("Execute")
        shots.append(browser.screenshot(out / "execute.png"))
        page.click("Hold")
        page.wait_state("Held")
        shots.append(browser.screenshot(out / "held.png"))
        page.click("Unhold")
        page.wait_state("Complete")
        shots.append(browser.screenshot(out / "complete.png"))
        page.start_job("usb_c", 3)
        page.wait_state("Execute")
        page.click("Abort")
        page.wait_state("Aborted")
        shots.append(browser.screenshot(out / "aborted.png"))
    finally:
        browser.close()
        proc.terminate()
        proc.wait(timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)
    return shots


if __name__ == "__main__":
    for path in capture(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/operator-page")):
        print(f"wrote {path}")
