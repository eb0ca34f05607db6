"""Logs survive the process: SIGKILL a running `cell run` at 30 random moments."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cell.errors import LogError
from cell.logs.audit import audit_log
from cell.sequence import STATES, TRANSITIONS
from tests.conftest import ROOT

KILLS = 30
SUCCESSORS = {
    s: {
        t["dest"]
        for t in TRANSITIONS
        if s in (t["source"] if isinstance(t["source"], list) else [t["source"]])
    }
    for s in STATES
}


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def _run_and_kill(log_dir, delay_s: float) -> list[str]:
    env = dict(os.environ, TOUCH2INSERT_TRACE_STATES="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cell.cli",
            "run",
            "usb_c",
            "--cycles",
            "3",
            "--estimator",
            "oracle",
            "--log-dir",
            str(log_dir),
            "--json",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    seen: list[str] = []
    started = threading.Event()

    def reader():
        for line in proc.stderr:
            if line.startswith("state: "):
                seen.append(line.split(": ", 1)[1].strip())
                started.set()

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    assert started.wait(120), "cell run never entered a state"
    time.sleep(delay_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    t.join(5)
    return seen


def test_sigkill_at_random_moments_keeps_completed_states(tmp_path):
    rng = np.random.default_rng(424242)
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    for i in range(KILLS):
        before = _digest(log_dir)
        index = log_dir / "index.jsonl"
        index_before = index.read_bytes() if index.exists() else b""
        seen = _run_and_kill(log_dir, float(rng.uniform(0.0, 2.5)))
        after = _digest(log_dir)
        for name, digest in before.items():  # nothing that existed was touched
            if name != "index.jsonl":
                assert after.get(name) == digest, f"kill {i}: {name} changed"
        if index.exists():  # the index only ever grows
            assert index.read_bytes().startswith(index_before)
        new = sorted(set(after) - set(before) - {"index.jsonl"})
        assert new, f"kill {i}: no log written"
        newest = max((log_dir / n for n in new), key=lambda p: p.stat().st_mtime)
        if newest.name.endswith(".opening"):
            # killed as the next cycle wrote its log's opening: no record of that cycle yet,
            # and the file is not a .part that a log tool would read
            assert seen[-1] in ("done", "aborted"), (i, newest.name, seen[-3:])
            assert len(new) == sum(s in ("done", "aborted") for s in seen) + 1, (i, new)
            continue
        audit = audit_log(newest)  # every log is audited, interrupted or not
        if newest.name.endswith(".part") and audit.outcome != "interrupted":
            # killed while the finished cycle's log was being closed: its outcome is durable,
            # the file is still a .part (not renamed, not indexed) and says it is incomplete
            assert not audit.complete and audit.final_state in ("done", "aborted"), audit
            assert seen[-1] in ("done", "aborted", "safe", "stiffness_insert"), seen[-3:]
        elif newest.name.endswith(".part"):
            assert audit.outcome == "interrupted" and audit.cause.startswith("interrupted in")
            logged = audit.final_state
            in_state = seen[-1]
            if in_state in ("done", "aborted"):
                # a cycle had ended and the next one opened its log: that log is idle, or has
                # just entered its first state (fsynced, killed before the print)
                ended = sum(s in ("done", "aborted") for s in seen)
                assert len(new) == ended + 1, (i, new, seen[-3:])
                in_state = "idle"
            # the process was in ``in_state`` (printed once durable) or had just entered a
            # successor whose transition was fsynced before the print
            assert logged == in_state or logged in SUCCESSORS[in_state], (i, logged, seen[-3:])


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    from cell.runner import Runner
    from tests.conftest import CONNECTORS, SIM_CELL

    d = tmp_path_factory.mktemp("fuzz")
    result = Runner(
        CONNECTORS / "audio_jack.yaml", SIM_CELL, seed=9, log_dir=d, estimator="oracle"
    ).run_cycle(0)
    return open(result.log, "rb").read()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_mutated_logs_never_crash_the_reader(real_log, tmp_path, data):
    blob = bytearray(real_log)
    kind = data.draw(st.sampled_from(["flip", "truncate", "insert", "zero_run"]))
    at = data.draw(st.integers(0, len(blob) - 1))
    if kind == "flip":
        blob[at] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        blob = blob[:at]
    elif kind == "insert":
        blob[at:at] = data.draw(st.binary(min_size=1, max_size=64))
    else:
        n = data.draw(st.integers(1, 4096))
        blob[at : at + n] = bytes(min(n, len(blob) - at))
    path = tmp_path / "mutated.mcap"
    path.write_bytes(bytes(blob))
    try:
        audit = audit_log(path)
    except LogError as exc:
        assert "mutated.mcap" in str(exc) and "\n" not in str(exc)
    else:
        assert audit.outcome in ("success", "failed", "interrupted")
