"""Every `cell` command and sub-command: --help works, a bad argument is one clear error with
exit 2 (never a traceback), and --json, where a command has it, is JSON whose numbers are
numbers."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

from cell.cli import app
from tests.conftest import ROOT


def _commands(cmd=None, path=()):
    cmd = cmd or typer.main.get_command(app)
    subs = getattr(cmd, "commands", None)
    if subs:
        if getattr(cmd, "invoke_without_command", False):
            yield path, cmd  # a group that is a command of its own too (`cell calibrate`)
        for name, sub in subs.items():
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


COMMANDS = {" ".join(path): cmd for path, cmd in _commands()}
WITH_JSON = sorted(
    name for name, cmd in COMMANDS.items()
    if any("--json" in getattr(p, "opts", []) for p in cmd.params)
)  # fmt: skip

#: per command, an invocation with a bad argument a user could plausibly type, and its code
BAD = {
    "run": (["usb_cc"], 2),
    "machine": (["--out", "/nonexistent-dir/diagram.mmd"], 2),
    "calibrate": (["--model", "foo"], 2),
    "calibrate collect": (
        ["--cell", "no_such_cell", "--ball-diameter-mm", "4", "--out", "/nonexistent-dir/c"],
        2,
    ),
    "estimate": (
        [
            "--recipe",
            "usb_c",
            "--peg",
            "/nonexistent-dir/p.png",
            "--hole",
            "/nonexistent-dir/h.png",
            "--background",
            "/nonexistent-dir/b.png",
        ],
        2,
    ),
    "doctor": (["--cell", "no_such_cell"], 2),
    "audit": (["missing.mcap"], 2),
    "replay": (["missing.mcap"], 2),
    "recipes validate": (["no_such_recipe"], 1),  # validation's own verdict: not valid
    "recipes schema": (["extra"], 2),
    "plugins list": (["extra"], 2),
    "bench estimation": (["--model", "foo", "--poses", "1", "--connector", "usb_c"], 2),
    "bench reconstruction": (["--model", "foo", "--poses", "1"], 2),
    "bench executors": (["--method", "magic", "--poses", "1"], 2),
    "bench sensor": (["--model", "cnn", "--poses", "1"], 2),
    "bench insertion": (["--connector", "usb_cc", "--cycles", "1"], 2),
    "bench logs": (["--runs", "0"], 2),
    "bench faults": (["--fault", "no such fault"], 2),
    "bench fuzz": (["--inputs", "0"], 2),
    "bench soak": (["--recipe", "usb_cc", "--cycles", "1"], 2),
    "logs ls": (["--since", "yesterdayy"], 2),
    "logs stats": (["--log-dir", "/nonexistent-dir"], 2),
    "logs verify": (["--log-dir", "/nonexistent-dir"], 2),
    "logs layout": (["--out", "/nonexistent-dir/layout.json"], 2),
    "logs repair": (["missing.mcap.part"], 2),
    "logs prune": (["--log-dir", "/nonexistent-dir", "--max-age-days", "1"], 2),
    "logs export": (["/nonexistent-dir", "--parquet", "/nonexistent-dir/x"], 2),
    "logs query": (["SELECT 1", "--parquet", "/nonexistent-dir"], 2),
    "serve": (["--cell", "no_such_cell"], 2),
    "report shift": (["--state-dir", "/nonexistent-dir"], 2),
    "users add": (
        ["/nonexistent-dir/users.yaml", "alice", "--role", "admin", "--password-stdin"],
        2,
    ),
    "users list": (["/nonexistent-dir/users.yaml"], 2),
    "bench serve": (["--parts", "1"], 2),
}

#: a value with its unit inside a string ("8936 ms"), which JSON output must not have
UNIT_IN_STRING = re.compile(r"^-?\d+(\.\d+)?\s*(ms|s|mm|N|Hz|°|%|samples/s)$")


def test_every_command_is_listed_here():
    assert set(BAD) == set(COMMANDS), "add the new command to BAD (and JSON_ARGS if --json)"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_works_with_both_spellings(name):
    runner = CliRunner()
    for flag in ("--help", "-h"):
        result = runner.invoke(app, [*name.split(), flag])
        assert result.exit_code == 0, result.output
        assert "Usage:" in result.output and result.exception is None


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_bad_argument_is_a_clear_error_without_a_traceback(name, tmp_path):
    args, code = BAD[name]
    proc = subprocess.run(
        [sys.executable, "-m", "cell.cli", *name.split(), *args],
        cwd=tmp_path,  # never from the checkout: names must resolve from anywhere
        capture_output=True,
        text=True,
        timeout=300,
    )
    text = proc.stdout + proc.stderr
    assert proc.returncode == code, text
    assert "Traceback" not in text and "internal error" not in text, text
    assert proc.stderr.strip(), "the error must be said on stderr"


def test_version_is_printed():
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0 and re.fullmatch(r"touch2insert \d+\.\d+\.\d+\n", result.output)


def _values(doc, key=""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _values(v, str(k))
    elif isinstance(doc, list):
        for v in doc:
            yield from _values(v, key)
    else:
        yield key, doc


def _keys(doc):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield str(k)
            yield from _keys(v)
    elif isinstance(doc, list):
        for v in doc:
            yield from _keys(v)


def _parse(text: str) -> list:
    """One JSON document, or JSON lines."""
    try:
        return [json.loads(text)]
    except json.JSONDecodeError:
        return [json.loads(line) for line in text.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A folder with one logged, indexed cycle (made by `cell run --json`)."""
    folder = tmp_path_factory.mktemp("surface")
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        result = CliRunner().invoke(
            app, ["run", "usb_c", "--cycles", "1", "--json", "--log-dir", str(folder / "logs")]
        )
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    assert result.exit_code in (0, 1), result.output
    return folder, result.stdout


def _json_args(name: str, folder: Path) -> list[str] | None:
    if name == "report shift":
        return ["--state-dir", str(_production_state(folder))]
    logs = folder / "logs"
    log = next(logs.glob("*.mcap"))
    if name == "estimate":
        return ["--recipe", "usb_c", *_frames_as_files(log, folder)]
    return {
        "run": None,  # the fixture ran it
        "doctor": ["--cell", "sim"],
        "audit": [str(log)],
        "replay": [str(log)],
        "recipes validate": ["usb_c", "sim"],
        "plugins list": [],
        "bench estimation": ["--poses", "1", "--connector", "audio_jack", "--method", "gt-height",
                             "--model", "lut"],
        "bench reconstruction": ["--poses", "1", "--connector", "audio_jack", "--model", "lut"],
        "bench executors": ["--poses", "2", "--connector", "audio_jack", "--method", "gt-height",
                            "--workers", "2"],
        "bench sensor": ["--poses", "1", "--connector", "audio_jack", "--presses", "6",
                         "--model", "lut", "--work", str(folder / "sensor")],
        "bench insertion": ["--cycles", "1", "--connector", "audio_jack", "--estimator", "oracle",
                            "--log-dir", str(folder / "bench-logs")],
        "bench faults": ["--fault", "estimator exception", "--state", "estimate"],
        "logs ls": ["--log-dir", str(logs)],
        "logs query": ["--log-dir", str(logs), "--named", "cycle-time-trend"],
        "bench logs": ["--runs", "20", "--cells", "2", "--repeats", "1"],
        "logs stats": ["--log-dir", str(logs)],
        "logs verify": ["--log-dir", str(logs)],
        "logs prune": ["--log-dir", str(logs), "--max-age-days", "3650", "--dry-run"],
        "bench serve": ["--parts", "2", "--rounds", "1", "--repeats", "1"],
    }[name]  # fmt: skip


def _frames_as_files(log: Path, folder: Path) -> list[str]:
    """The log's peg, hole and background frames written as PNG files: their options."""
    import cv2

    from cell.logs.read import read_log
    from cell.logs.replay import logged_frames

    args = []
    for kind, frame in logged_frames(read_log(log)).items():
        path = folder / f"frame-{kind}.png"
        cv2.imwrite(str(path), frame.image[:, :, ::-1])
        args += [f"--{kind}", str(path)]
    return args


def _production_state(folder: Path) -> Path:
    """A production database with one finished part (what `cell serve` would have kept)."""
    from cell.production.store import ProductionStore

    state = folder / "state"
    if state.exists():
        return state
    store = ProductionStore(state / "production.sqlite")
    store.record_state("Execute", "Production")
    job = store.add_job("usb_c", 1)
    store.begin_part(job, "r1", "Production")
    cause = "estimate: confidence 0.4 below 0.6"
    store.finish_part("r1", {"outcome": "failed", "cause": cause, "failure_kind": "estimation",
                             "cycle_s": 1.5, "log": "r1.mcap"})  # fmt: skip
    store.close()
    return state


@pytest.mark.parametrize("name", WITH_JSON)
def test_json_output_parses_and_its_numbers_are_numbers(name, logged, monkeypatch, tmp_path):
    folder, run_stdout = logged
    monkeypatch.setenv("TOUCH2INSERT_CACHE", str(tmp_path / "cache"))
    args = _json_args(name, folder)
    if args is None:
        text = run_stdout
    else:
        handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
        try:
            result = CliRunner().invoke(app, [*name.split(), *args, "--json"])
        finally:
            signal.signal(signal.SIGINT, handlers[0])
            signal.signal(signal.SIGTERM, handlers[1])
        assert result.exception is None or isinstance(result.exception, SystemExit), result.output
        assert result.exit_code in (0, 1), result.output
        text = result.stdout
    docs = _parse(text)
    assert docs, f"{name} --json printed nothing"
    for key, value in _values(docs):
        if isinstance(value, str):
            assert not UNIT_IN_STRING.match(value.strip()), f"{name}: {key}={value!r}"
            if key in ("seed", "cycle", "runs", "poses", "cycles"):
                raise AssertionError(f"{name}: {key} is a string: {value!r}")
    for key in _keys(docs):
        assert " " not in key or name.startswith("bench"), f"{name}: key with spaces {key!r}"


def test_the_readme_quick_start_commands_exist():
    text = (ROOT / "README.md").read_text()
    for line in re.findall(r"^\| `cell ([a-z]+(?: [a-z]+)?)", text, flags=re.M):
        head = line if line in COMMANDS else line.split()[0]
        assert any(c == head or c.startswith(head + " ") for c in COMMANDS), line
