"""The ``cell`` command as a user runs it (subprocesses, real files)."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import CONNECTORS, ROOT
from tests.helpers import recipe_copy

CELL = [sys.executable, "-m", "cell.cli"]


def cell(*args, cwd=ROOT, check=False):
    return subprocess.run(
        [*CELL, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=600, check=check
    )


def test_run_json_prints_one_object_per_cycle_with_the_promised_keys(tmp_path):
    proc = cell(
        "run", "audio_jack", "--cycles", "2", "--seed", "4", "--json", "--log-dir", tmp_path
    )
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(lines) == 2
    for i, rec in enumerate(lines):
        assert rec["cycle"] == i
        assert {"cycle", "outcome", "cause", "estimate", "truth", "error", "cycle_s", "log"} <= set(
            rec
        )
        assert set(rec["estimate"]) >= {"x_mm", "y_mm", "theta_deg", "confidence"}
        assert set(rec["error"]) == {"trans_mm", "rot_deg"}
        assert Path(rec["log"]).exists()
    ok = all(rec["outcome"] == "success" for rec in lines)
    assert proc.returncode == (0 if ok else 1)


def test_run_exits_nonzero_when_a_cycle_fails_and_names_the_cause(tmp_path):
    bad = recipe_copy(tmp_path, min_confidence=1.0, retouch_retries=0)
    proc = cell("run", bad, "--log-dir", tmp_path / "logs")
    assert proc.returncode == 1
    assert "below recipe minimum 1.00" in proc.stdout
    assert "0/1" in proc.stdout


def test_run_with_a_bad_recipe_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    proc = cell("run", bad, "--log-dir", tmp_path)
    assert proc.returncode == 2
    assert "bad.yaml" in proc.stderr and "missing required field" in proc.stderr


def test_oracle_run_is_labelled(tmp_path):
    proc = cell("run", "lightning", "--estimator", "oracle", "--log-dir", tmp_path)
    assert "ORACLE" in proc.stdout


def test_recipes_validate_reports_each_file(tmp_path):
    shipped = sorted(CONNECTORS.glob("*.yaml"))
    good = cell("recipes", "validate", *shipped, "recipes/cells/sim.yaml")
    assert good.returncode == 0 and good.stdout.count("OK ") == len(shipped) + 1
    # what the drawing decides is printed: the symmetry, and the reversal touch where needed
    m12 = next(line for line in good.stdout.splitlines() if "'m12_a'" in line)
    assert "symmetry none, reversal touch" in m12
    assert "symmetry 180° (order 2))" in good.stdout and good.stdout.count("reversal touch") == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsymmetry_deg: 70\n")
    proc = cell("recipes", "validate", bad)
    assert proc.returncode == 1 and "symmetry_deg" in proc.stderr
    # an asymmetric outline declared round: the field is named, with what the drawing has
    turned = tmp_path / "usb_b_round.yaml"
    turned.write_text((CONNECTORS / "usb_b.yaml").read_text() + "symmetry_deg: 360\n")
    proc = cell("recipes", "validate", turned)
    assert proc.returncode == 1
    assert "symmetry_deg: declared 360 (round)" in proc.stderr and "symmetry none" in proc.stderr


def test_schema_and_plugins_and_diagram():
    schema = json.loads(cell("recipes", "schema", check=True).stdout)
    assert "connector_recipe" in schema
    plugins = cell("plugins", "list", check=True).stdout
    for name in ("taxim_sim", "touch2insert", "oracle", "mcap"):
        assert name in plugins
    assert cell("machine", "--diagram", check=True).stdout.startswith("stateDiagram-v2")


def test_calibrate_retrains_a_loadable_mlp(tmp_path):
    from plugins.estimator.gradient_models import MLPGradientModel

    out = tmp_path / "mlp.npz"
    proc = cell("calibrate", "--frames", "6", "--epochs", "3", "--output", out)
    assert proc.returncode == 0, proc.stderr
    model = MLPGradientModel.load(out)
    gx, gy = model.predict(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320, 3), np.uint8))
    assert gx.shape == (240, 320) and np.isfinite(gx).all()


def bench(tmp_path, *args):
    """``cell bench ...`` with the dataset cache in ``tmp_path``."""
    import os

    env = {**os.environ, "TOUCH2INSERT_CACHE": str(tmp_path / "cache")}
    return subprocess.run(
        [*CELL, "bench", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )


def test_bench_estimation_json_reports_every_statistic_beside_the_paper(tmp_path):
    args = ["estimation", "--connector", "lightning", "--poses", "2", "--seed", "5"]
    args += ["--method", "touch2insert", "--method", "gt-height", "--model", "mlp", "--json"]
    proc = bench(tmp_path, *args)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    rows = {r["method"]: r for r in doc["rows"]}
    assert doc["seed"] == 5 and doc["software"].startswith("touch2insert")
    row = rows["touch2insert[mlp]"]
    assert row["poses"] == 2 and row["failed"] == 0 and row["paper trans"] == "0.78 (0.3)"
    assert 0 <= row["trans mean"] < 1.0 and row["trans worst"] >= row["trans mean"]
    assert row["time median"] > 0 and "rot p95" in row
    assert rows["gt-height"]["trans mean"] < 0.3  # the registration alone, on true heights
    again = bench(tmp_path, *args)  # the second run reads the cached renders
    assert [r["trans mean"] for r in json.loads(again.stdout)["rows"]] == [
        r["trans mean"] for r in doc["rows"]
    ]


def test_bench_estimation_in_bfloat16_names_its_rows_and_refuses_other_models(tmp_path):
    args = ["estimation", "--connector", "audio_jack", "--poses", "1", "--seed", "5"]
    args += ["--method", "touch2insert", "--method", "touch2insert+retouch", "--model", "cnn"]
    proc = bench(tmp_path, *args, "--precision", "bfloat16", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["method"]: r for r in json.loads(proc.stdout)["rows"]}
    assert set(rows) == {"touch2insert[cnn,bfloat16]", "touch2insert[cnn,bfloat16]+retouch"}
    assert 0 <= rows["touch2insert[cnn,bfloat16]"]["trans mean"] < 1.0
    mlp = bench(tmp_path, "estimation", "--poses", "1", "--model", "mlp", "--precision", "bfloat16")
    assert mlp.returncode == 2 and "bfloat16 is for ['cnn'], not 'mlp'" in mlp.stderr
    typo = bench(tmp_path, "estimation", "--poses", "1", "--precision", "fp16")
    assert typo.returncode == 2 and "precision: Input should be 'float32' or" in typo.stderr


def test_bench_estimation_on_a_development_pose_set_says_so_and_refuses_unknown_sets(tmp_path):
    args = ["estimation", "--connector", "audio_jack", "--poses", "2", "--seed", "78"]
    args += ["--pose-set", "edge", "--method", "gt-height", "--model", "cnn", "--json"]
    proc = bench(tmp_path, *args)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["pose_set"] == "edge" and doc["seed"] == 78
    assert doc["title"].startswith("Estimation on development poses (edge, seed 78)")
    (row,) = doc["rows"]
    assert row["poses"] == 2 and 0 <= row["trans mean"] < 0.5
    bogus = bench(tmp_path, "estimation", "--poses", "1", "--pose-set", "test")
    assert (
        bogus.returncode == 2
        and "--pose-set must be one of ['grid', 'random', 'edge', 'inner', 'edge-lattice']"
        in (bogus.stderr)
    )
    swept = bench(tmp_path, "estimation", "--sweep", "--pose-set", "random")
    assert swept.returncode == 2 and "--sweep draws its own poses" in swept.stderr


def test_bench_estimation_per_pose_writes_every_estimate_that_makes_the_table(tmp_path):
    args = ["estimation", "--connector", "usb_c", "--poses", "2", "--seed", "78"]
    args += ["--pose-set", "edge", "--method", "touch2insert", "--method", "gt-height"]
    args += ["--model", "cnn"]
    proc = bench(tmp_path, *args, "--per-pose", "--out", tmp_path / "out", "--json")
    assert proc.returncode == 0, proc.stderr
    table = {r["method"]: r for r in json.loads(proc.stdout)["rows"]}
    with (tmp_path / "out" / "estimation-poses.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["pose"]) for r in rows] == [
        ("touch2insert[cnn]", "0"), ("touch2insert[cnn]", "1"),
        ("gt-height", "0"), ("gt-height", "1"),
    ]  # fmt: skip
    for method, row in table.items():
        mine = [float(r["trans mm"]) for r in rows if r["method"] == method]
        assert np.mean(mine) == pytest.approx(row["trans mean"], abs=1e-4)
    for r in rows:  # edge poses: openings run off the view, and the cell says so
        assert r["doubt"] == (
            "hole opening cut by the edge of the view, though a view centred on it holds it"
        )  # a USB-C opening fits the view: seen cut, never inserted on as it stands
        assert r["insertable"] == "False" and 0.0 < float(r["confidence"]) <= 1.0
    alone = bench(tmp_path, "estimation", "--poses", "1", "--per-pose")
    assert alone.returncode == 2 and "give --out" in alone.stderr


def test_bench_reconstruction_writes_markdown_and_csv(tmp_path):
    proc = bench(
        tmp_path, "reconstruction", "--connector", "usb_c", "--poses", "1", "--out", tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((tmp_path / "reconstruction.csv").open()))
    assert {(r["part"], r["model"]) for r in rows} == {
        (p, m) for p in ("peg", "hole") for m in ("lut", "mlp", "cnn")
    }
    assert all(0 < float(r["Gx"]) < 0.05 and float(r["paper MLP Gx"]) > 0 for r in rows)
    assert "| usb_c | peg |" in (tmp_path / "reconstruction.md").read_text()


def test_bench_insertion_labels_the_oracle_and_counts_causes(tmp_path):
    args = ["insertion", "--connector", "audio_jack", "--cycles", "1", "--estimator", "oracle"]
    proc = bench(tmp_path, *args, "--log-dir", tmp_path / "logs", "--json")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)["rows"]
    assert row["estimator"] == "oracle (ORACLE)" and row["cycles"] == 1
    assert row["success"] == 1 and row["paper (real robot)"] == "19/20"


def test_calibrating_an_unknown_model_names_the_known_ones():
    proc = cell("calibrate", "--model", "resnet")
    assert proc.returncode == 2 and "known: ['cnn', 'lut', 'mlp']" in proc.stderr


def test_a_refused_estimates_error_is_marked_and_left_out_of_the_run_summary():
    """A cycle that failed at the estimate never acted on it: its line marks the error
    'refused' and the summary's error rows count only the estimates the cell acted on."""
    from cell.cli.run import _cycle_line, _summary_table
    from cell.runner import CycleResult, summarize

    def cycle(n: int, outcome: str, failed_state: str, trans_mm: float) -> CycleResult:
        error = {"trans_mm": trans_mm, "rot_deg": 0.5}
        cause = "" if outcome == "success" else "why"
        return CycleResult(n, outcome, cause, failed_state, None, None, error, 1.0, None, 0.2,
                           0, "log", "touch2insert", False)  # fmt: skip

    results = [cycle(0, "success", "", 0.05), cycle(1, "failed", "estimate", 31.3),
               cycle(2, "failed", "stiffness_insert", 0.4)]  # fmt: skip
    assert "refused" in _cycle_line(results[1])
    assert "refused" not in _cycle_line(results[0]) + _cycle_line(results[2])
    s = summarize(results)
    assert s["refused_estimates"] == 1 and s["max_trans_mm"] == 0.4
    assert abs(s["mean_trans_mm"] - 0.225) < 1e-9
    from rich.console import Console

    console = Console(width=120, record=True, file=io.StringIO())
    console.print(_summary_table(s, Path("logs")))
    text = console.export_text()
    assert "refused estimates" in text and "1 (not in the errors above)" in text
    assert "mean 0.225 mm, worst 0.400 mm" in text
