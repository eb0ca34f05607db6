"""The operator's page in a real headless Chromium against `cell serve` on the simulated cell:
a viewer sees and cannot command (buttons disabled, 403), an operator runs a 5-part job with a
Hold midway, a failed part's audit opens from the results table."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from bench.browser import Browser, OperatorPage, chromium
from cell.production.users import add_user
from tests.conftest import CONNECTORS
from tests.plc import free_port

pytestmark = pytest.mark.skipif(chromium() is None, reason="chromium is not installed")


def _serve(tmp_path, web: int) -> subprocess.Popen:
    weak = yaml.safe_load((CONNECTORS / "usb_c.yaml").read_text())
    weak["name"] = "usb_c_weak"
    # a confidence no touch reaches: every estimate is refused (a force limit low enough to
    # stall is refused by validation: it must exceed the mating force, which the contact
    # model then reaches without a stall when the estimate is good)
    weak["process"]["min_confidence"] = 0.99
    folder = tmp_path / "recipes" / "connectors"
    folder.mkdir(parents=True)
    (folder / "usb_c_weak.yaml").write_text(yaml.safe_dump(weak, sort_keys=False))
    add_user(tmp_path / "users.yaml", "alice", "operator", "pw-a")
    add_user(tmp_path / "users.yaml", "bob", "viewer", "pw-b")
    return subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--endpoint",
         f"opc.tcp://127.0.0.1:{free_port()}", "--web", f"127.0.0.1:{web}", "--users",
         str(tmp_path / "users.yaml"), "--seed", "4"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def test_viewer_and_operator_on_the_operator_page(tmp_path):
    port = free_port()
    proc = _serve(tmp_path, port)
    page = None
    try:
        page = Browser(tmp_path / "profile")
        url = f"http://127.0.0.1:{port}/"
        op = OperatorPage(page, url)
        op.open()
        op.wait_state("Stopped", 120)
        # a viewer: sees everything, every button disabled, the server refuses with 403
        op.sign_in("bob", "pw-b")
        assert page.js("[...document.querySelectorAll('#buttons button')].every(b => b.disabled)")
        status = page.js("fetch('/api/command/Reset', {method: 'POST'}).then(r => r.status)")
        assert status == 403
        op.sign_out()
        # an operator: a job of 5 with a Hold midway
        op.sign_in("alice", "pw-a")
        assert page.js("document.getElementById('cmd-Reset').disabled") is False
        assert page.js("document.getElementById('cmd-Hold').disabled") is True  # not in Stopped
        op.start_job("usb_c", 5)
        op.produced_at_least(2)
        op.click("Hold")
        op.wait_state("Held")
        op.click("Unhold")
        op.wait_state("Complete")
        assert page.js("document.getElementById('produced').textContent") == "5"
        assert page.js("document.getElementById('oee').textContent").endswith("· Q 100 %)")
        page.wait("document.getElementById('img-hole').naturalWidth === 320", "the hole image")
        assert page.js("Number(document.body.dataset.images)") >= 2  # updated with the parts
        assert page.js("Number(document.getElementById('wrench').dataset.samples)") > 10
        # the registration drawn on the hole image; every device of the open cell up
        page.wait("Number(document.getElementById('overlay').dataset.points) > 50", "overlay")
        assert page.js("document.querySelectorAll('#overlay polyline').length") >= 2  # + truth
        assert "confidence" in page.js("document.getElementById('estimate-line').textContent")
        assert page.js("document.querySelectorAll('#devices tr[data-ok=true]').length") >= 3
        assert page.js("document.body.dataset.devicesDown") == "0"
        # a failed part: its audit opens from the table
        op.start_job("usb_c_weak", 1)
        op.wait_state("Complete")
        first = page.js("document.querySelector('#results tr td:nth-child(2)').textContent")
        assert first == "failed"
        audit = page.js("document.querySelector('#results tr a.audit').href")
        assert audit.startswith(url + "audit/usb_c_weak-")
        page.open(audit)
        text = page.js("document.body.innerText")
        assert "confidence" in text and "usb_c_weak" in text
        # the server goes away: the page says stale instead of freezing its numbers
        page.open(url)
        page.wait("document.body.dataset.state === 'Complete'", "the page is back")
        proc.terminate()
        proc.wait(timeout=120)
        page.wait("document.body.classList.contains('stale')", "stale shown", 30)
    finally:
        if page is not None:
            page.close()
        proc.terminate()
        output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, output
