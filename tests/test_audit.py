"""Audit, index, repair: logs answer what happened, survive damage, and detect tampering."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from cell.errors import LogError
from cell.logs import index as logindex
from cell.logs.audit import audit_log
from cell.logs.read import read_log
from cell.logs.repair import repair
from cell.runner import Runner
from tests.conftest import CONNECTORS, ROOT, SIM_CELL
from tests.helpers import recipe_copy


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cell.cli", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory):
    """Three indexed runs: two successes and one failed (low confidence after re-touches)."""
    base = tmp_path_factory.mktemp("runs")
    logs = base / "logs"
    runner = Runner(CONNECTORS / "lightning.yaml", SIM_CELL, seed=2, log_dir=logs)
    ok = [runner.run_cycle(i) for i in range(2)]
    bad_recipe = recipe_copy(base, "usb_c", min_confidence=0.99, retouch_retries=1)
    failed = Runner(bad_recipe, SIM_CELL, seed=2, log_dir=logs).run_cycle(0)
    assert [r.outcome for r in ok] == ["success", "success"] and failed.outcome == "failed"
    return logs, ok, failed


def test_audit_of_a_success_has_the_whole_timeline(log_dir):
    _, ok, _ = log_dir
    a = audit_log(ok[0].log)
    assert a.outcome == "success" and a.complete and a.exit_code == 0
    assert [s.state for s in a.states] == [
        "grasp_from_jig",
        "approach",
        "touch",
        "estimate",
        "pre_insert",
        "stiffness_insert",
        "done",
    ]
    assert all(s.duration_s is not None and s.duration_s >= 0 for s in a.states)
    assert a.estimate["confidence"] == pytest.approx(ok[0].estimate["confidence"])
    assert a.max_force_n <= a.force_limit_n == 15.0


def test_audit_of_a_failure_names_state_and_evidence(log_dir):
    _, _, failed = log_dir
    a = audit_log(failed.log)
    assert a.outcome == "failed" and a.exit_code == 1 and a.retouches == 1
    assert a.cause.startswith("estimate: confidence")
    assert "recipe minimum 0.99" in a.cause and "after 1 re-touch" in a.cause


def test_audit_cli_json_and_exit_codes(log_dir):
    _, ok, failed = log_dir
    good = cli("audit", ok[1].log, "--json")
    assert good.returncode == 0 and json.loads(good.stdout)["outcome"] == "success"
    bad = cli("audit", failed.log)
    assert bad.returncode == 1 and "cause: estimate:" in bad.stdout


def test_timeline_does_not_decompress_image_chunks(log_dir):
    _, ok, _ = log_dir
    log = read_log(ok[0].log, topics=["/cell/state"])
    assert {m.topic for m in log.messages} == {"/cell/state"}


@pytest.mark.parametrize("damage", ["zero", "not_mcap", "flip", "truncate_magic"])
def test_corrupt_logs_get_one_line_and_exit_2(log_dir, tmp_path, damage):
    _, ok, _ = log_dir
    target = tmp_path / "damaged.mcap"
    data = bytearray(open(ok[0].log, "rb").read())
    if damage == "zero":
        data = bytearray()
    elif damage == "not_mcap":
        data = bytearray(b"name: usb_c\n" * 50)
    elif damage == "flip":
        mid = len(data) // 2
        data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
    elif damage == "truncate_magic":
        data = data[:6]
    target.write_bytes(bytes(data))
    proc = cli("audit", target)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "damaged.mcap" in lines[0] and "Traceback" not in proc.stderr


def test_truncated_log_is_audited_as_interrupted_and_repaired(log_dir, tmp_path):
    _, ok, _ = log_dir
    data = open(ok[0].log, "rb").read()
    part = tmp_path / "cut.mcap.part"
    part.write_bytes(data[: int(len(data) * 0.7)])
    a = audit_log(part)
    assert not a.complete and a.outcome == "interrupted" and a.exit_code == 1
    assert a.cause.startswith(f"interrupted in {a.final_state}")
    assert len(a.states) >= 2
    fixed, torn = repair(part)
    assert fixed.name == "cut.mcap" and not part.exists() and torn
    again = read_log(fixed)
    assert again.complete and "repair" in again.metadata
    assert audit_log(fixed).final_state == a.final_state


def test_index_lists_every_run_and_verifies(log_dir):
    logs, ok, failed = log_dir
    assert logindex.verify(logs) == []
    rows = logindex.read(logs)
    assert [r["file"] for r in rows] == [r.log.rsplit("/", 1)[1] for r in [*ok, failed]]
    proc = cli("logs", "ls", "--log-dir", logs, "--failed")
    assert proc.returncode == 0 and proc.stdout.count("\n") == 1 and "usb_c" in proc.stdout
    stats = cli("logs", "stats", "--log-dir", logs)
    assert "lightning" in stats.stdout and "100.0 %" in stats.stdout


@pytest.mark.parametrize(
    "tamper,expect",
    [
        ("edit_line", "edited"),
        ("delete_line", "chain broken"),
        ("insert_line", "chain broken"),
        ("edit_file", "was modified"),
        ("delete_file", "missing"),
        ("add_file", "not in the index"),
    ],
)
def test_verify_detects_tampering(log_dir, tmp_path, tamper, expect):
    logs, _, _ = log_dir
    copy = tmp_path / "logs"
    shutil.copytree(logs, copy)
    index = copy / logindex.INDEX_NAME
    lines = index.read_text().splitlines(keepends=True)
    first = json.loads(lines[0])
    if tamper == "edit_line":
        lines[1] = lines[1].replace('"success"', '"failed"')
    elif tamper == "delete_line":
        del lines[1]
    elif tamper == "insert_line":
        lines.insert(1, lines[0])
    if tamper in ("edit_line", "delete_line", "insert_line"):
        index.write_text("".join(lines))
    elif tamper == "edit_file":
        path = copy / first["file"]
        data = bytearray(path.read_bytes())
        data[100] ^= 1
        path.write_bytes(bytes(data))
    elif tamper == "delete_file":
        (copy / first["file"]).unlink()
    elif tamper == "add_file":
        shutil.copy(copy / first["file"], copy / "stranger.mcap")
    problems = [str(p) for p in logindex.verify(copy)]
    assert any(expect in p for p in problems), problems
    proc = cli("logs", "verify", "--log-dir", copy)
    assert proc.returncode == 2


def test_audit_flags_a_log_whose_hash_differs_from_the_index(log_dir, tmp_path):
    logs, ok, _ = log_dir
    copy = tmp_path / "logs"
    shutil.copytree(logs, copy)
    name = ok[0].log.rsplit("/", 1)[1]
    path = copy / name
    data = bytearray(path.read_bytes())
    # change a byte inside the attachment text (CRC-free content) so the file still parses
    at = data.find(b"usb_c") if b"usb_c" in data else data.find(b"lightning")
    data[at] = ord("L")
    path.write_bytes(bytes(data))
    proc = cli("audit", path)
    assert proc.returncode == 2
    assert "tampered" in proc.stderr or "corrupt" in proc.stderr


def test_read_log_raises_log_error_for_missing_file(tmp_path):
    with pytest.raises(LogError, match="cannot read"):
        read_log(tmp_path / "nope.mcap")


def test_replay_reproduces_the_logged_estimate_exactly(log_dir):
    from cell.logs.replay import replay_log

    _, ok, _ = log_dir
    r = replay_log(ok[0].log)
    assert r.identical and r.replayed_outcome == "success"
    assert r.replayed_error == pytest.approx(r.logged_error)


def test_replay_failed_runs_with_another_estimator_prints_before_and_after(log_dir):
    logs, _, failed = log_dir
    proc = cli("replay", logs, "--failed", "--estimator", "oracle")
    assert proc.returncode == 0, proc.stderr
    name = failed.log.rsplit("/", 1)[1]
    table, changed = proc.stdout.split("changed decisions: ")
    assert name in table and table.count(".mcap") == 1
    assert "0.000 mm 0.00°" in table  # the oracle's error after
    assert changed.startswith("1 of 1") and f"{name}: failed → success" in changed


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_of_a_changed_recipe_shows_its_diff_against_the_shipped_one(log_dir, tmp_path):
    from cell.logs.report import write_report

    _, _, failed = log_dir
    text = write_report(failed.log, tmp_path / "report").read_text()
    assert "estimate: confidence" in text
    assert "recipe against the shipped usb_c.yaml" in text
    assert "+  min_confidence: 0.99" in text  # the logged (changed) value, as a diff line


def test_report_renders_in_a_real_browser_with_every_figure(log_dir, tmp_path):
    from cell.logs.report import CAPTIONS, write_report

    _, ok, _ = log_dir
    page = write_report(ok[0].log, tmp_path / "report")
    pngs = sorted(p.name for p in (tmp_path / "report").glob("*.png"))
    expected = {"tactile", "height_maps", "registration", "wrench", "force_depth", "timeline"}
    assert expected == {p.removesuffix(".png") for p in pngs}
    text = page.read_text()
    assert text.count("data:image/png;base64,") == len(pngs)
    for stem in expected:  # each figure says what it is, not its file name
        assert f"<figcaption>{CAPTIONS[stem]}</figcaption>" in text.replace("&#x27;", "'")
    assert "software touch2insert" in text and "recipe hash <code>" in text
    assert "estimate error against the SIMULATION TRUTH" in text
    assert "the same as the shipped one" in text  # lightning ran unchanged
    browser = _chromium()
    if browser is None:
        pytest.skip("chromium is not installed (make test installs Debian's chromium)")
    proc = subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert f'data-figures-loaded="{len(pngs)}/{len(pngs)}"' in proc.stdout


def test_audit_names_an_estimate_turned_by_a_turn_the_part_does_not_allow():
    from cell.logs.audit import Audit, _estimate_error, cause_sentence
    from cell.symmetry import Symmetry

    estimate = {"T_sp_sh": {"x_mm": 1.02, "y_mm": 0.5, "theta_deg": 208.0}, "confidence": 0.9}
    truth = {"T_sp_sh_true": {"x_mm": 1.0, "y_mm": 0.5, "theta_deg": 30.0}}
    a = Audit(
        "f.mcap", "r", "usb_b", "0", True, "failed",
        "stiffness_insert: missed the chamfer", "stiffness_insert",
        estimate=estimate, symmetry="none",
    )  # fmt: skip
    a.estimate_error = _estimate_error(estimate, truth, Symmetry(1))
    sentence = cause_sentence(a)
    assert "estimate turned 178° from the hole; the part has no rotational symmetry" in sentence
    assert "error 0.02 mm / 178.0° against the simulation's truth" in sentence
    # a 180° symmetric part turned half way is not turned at all
    a.estimate_error = _estimate_error(estimate, truth, Symmetry(2))
    a.symmetry = "180° (order 2)"
    assert "turned" not in cause_sentence(a)


def test_the_foxglove_layout_names_only_topics_and_fields_the_log_has(log_dir):
    from cell.logs.read import read_log
    from plugins.logger.foxglove_layout import layout_json, referenced_paths
    from plugins.logger.schemas import TOPICS

    shipped = (ROOT / "docs/foxglove/touch2insert-layout.json").read_text()
    assert shipped == layout_json(), "regenerate: cell logs layout --out docs/foxglove/..."
    _, ok, _ = log_dir
    log = read_log(ok[0].log)
    paths = referenced_paths(json.loads(shipped))
    assert {"/robot/wrench.depth_mm", "/tactile/hole", "/cell/state.dest"} <= paths
    channels = {c.topic for c in log.channels.values()}
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in TOPICS and topic in channels, f"{path}: no such channel in a run log"
        if fields:
            assert fields in TOPICS[topic]["properties"], path
            assert all(fields in m.json() for m in log.topic(topic)), path
    assert log.topic("/robot/wrench")[-1].json()["depth_mm"] > 0
