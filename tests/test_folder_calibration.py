"""Calibrating a sensor from its own ball presses (``cell calibrate --from``), on presses of
"another sensor" this project renders (bench/other_sensor.py), written in the GelSight SDK's
layout: labels found automatically, a held-out MAE, an identity beside the weights, the
shipped weights never touched, and a calibration the estimator checks before it uses it."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cell.cli import app
from plugins.estimator.gradient_models import WEIGHTS_DIR

#: the scale the other sensor's presses are rendered at (Taxim's Mini at 240×320)
RENDER_MM_PER_PX = 18.88 / 320


@pytest.fixture(scope="module")
def other_sensor_presses(tmp_path_factory):
    from bench.other_sensor import write_ball_presses

    return write_ball_presses(tmp_path_factory.mktemp("calib"), count=12, seed=5)


def _shipped_hashes() -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in WEIGHTS_DIR.glob("*.npz")}


def test_automatic_labels_find_the_presses_the_rig_made(other_sensor_presses):
    from plugins.estimator.calibration_folder import read_folder
    from plugins.estimator.folder_calibration import label_presses

    truth = json.loads((other_sensor_presses / "bench-truth.json").read_text())["presses"]
    labelled, unsure = label_presses(read_folder(other_sensor_presses))
    assert len(labelled) + len(unsure) == 12 and len(labelled) >= 10
    where = {t["reldir"]: t["centre_px"] for t in truth}
    offsets = [np.hypot(p.label.x_px - where[p.press.reldir][0],
                        p.label.y_px - where[p.press.reldir][1]) for p in labelled]  # fmt: skip
    assert np.median(offsets) < 2.0 and max(offsets) < 6.0, offsets


def test_calibrate_from_an_sdk_folder_writes_weights_and_identity_not_the_shipped(
    other_sensor_presses, tmp_path
):
    from cell.calibration import read_identity
    from plugins.estimator.gradient_models import load_model

    before = _shipped_hashes()
    out = tmp_path / "sensor-A.npz"
    result = CliRunner().invoke(app, ["calibrate", "--from", str(other_sensor_presses), "--model",
                                      "lut", "--mm-per-pixel", str(RENDER_MM_PER_PX), "--serial",
                                      "GSM-0042", "--out", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "held out" in result.output and "automatically" in result.output
    identity = read_identity(out)
    assert identity.sensor_serial == "GSM-0042" and identity.model == "lut"
    assert identity.presses_held_out >= 1 and identity.presses_trained >= 8
    assert 0.0 < identity.held_out_mae < 0.5 and np.isfinite(identity.train_mae)
    assert identity.mm_per_pixel == RENDER_MM_PER_PX and identity.age_days() < 1.0
    assert set(identity.frames) >= {"background_mean_rgb", "contact_colour_bins"}
    gx, _ = load_model("lut", out).predict(np.zeros((240, 320, 3), np.uint8),
                                           np.zeros((240, 320, 3), np.uint8))  # fmt: skip
    assert np.isfinite(gx).all()
    assert _shipped_hashes() == before


def test_the_shipped_weights_are_written_only_when_asked():
    result = CliRunner().invoke(app, ["calibrate", "--model", "mlp", "--out",
                                      str(WEIGHTS_DIR / "mlp.npz")])  # fmt: skip
    assert result.exit_code == 2 and "--overwrite-shipped" in result.output


def test_a_calibration_without_identity_or_of_another_model_is_refused_by_the_config(tmp_path):
    from cell.params import params_problems
    from plugins.estimator.settings import Touch2InsertParams

    weights = tmp_path / "x.npz"
    weights.write_bytes(b"")
    problems = params_problems(Touch2InsertParams, {"calibration": str(weights)})
    assert problems and "x.json: no calibration identity" in problems[0]
    (tmp_path / "x.json").write_text(json.dumps({"model": "lut"}))
    problems = params_problems(Touch2InsertParams, {"calibration": str(weights)})
    assert problems and "x.json" in problems[0]
    assert params_problems(Touch2InsertParams, {"calibration": str(tmp_path / "none.npz")})


def test_frames_at_another_scale_than_the_calibration_are_refused(
    other_sensor_presses, tmp_path, recipes
):
    from cell.contracts import PluginContext, TactileFrame
    from cell.errors import EstimationError
    from plugins.estimator.calibration_folder import read_folder
    from plugins.estimator.folder_calibration import calibrate_folder
    from plugins.estimator.touch2insert import Touch2InsertEstimator

    done = calibrate_folder(read_folder(other_sensor_presses), "lut", RENDER_MM_PER_PX)
    weights = tmp_path / "lut-a.npz"
    done.model.save(weights)
    done.identity.write(weights)
    params = {"calibration": str(weights), "threads": 1}
    estimator = Touch2InsertEstimator(params, PluginContext(recipes["usb_c"], 0, None))
    health = estimator.health()
    assert health["calibration_mm_per_pixel"] == RENDER_MM_PER_PX
    assert health["calibration"] == str(weights) and health["calibration_age_days"] < 1.0
    image = np.zeros((240, 320, 3), np.uint8)
    frames = [TactileFrame(image, 0.0634, 0.0, kind) for kind in ("peg", "hole", None)]
    with pytest.raises(EstimationError, match="0.0634 mm/px, but the calibration .* is for 0.059"):
        estimator.estimate(*frames)


def _with_blank_press(source, tmp_path):
    """A copy of the folder with one more press that touched nothing (the background)."""
    import shutil

    root = tmp_path / "calib"
    shutil.copytree(source, root)
    (root / "4.000mm" / "99").mkdir(parents=True)
    shutil.copy(root / "background.png", root / "4.000mm" / "99" / "gelsight.png")
    with (root / "catalog.csv").open("a") as f:
        f.write("4.000mm/99,4\n")
    return root


def _edit(csv_path, reldir, **cells):
    import csv

    rows = list(csv.DictReader(csv_path.open()))
    for row in rows:
        if row["reldir"] == reldir:
            row.update(cells)
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_unsure_presses_go_to_a_labels_file_and_come_back_as_label_npz(
    other_sensor_presses, tmp_path
):
    root = _with_blank_press(other_sensor_presses, tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["calibrate", "--from", str(root), "--label-only"])
    assert result.exit_code == 0, result.output
    assert "set aside 4.000mm/99: no contact" in result.output
    csv_path = root / "labels-to-check.csv"
    assert (root / "labels-to-check.png").is_file()
    assert "4.000mm/99,,,," in csv_path.read_text()
    _edit(csv_path, "4.000mm/99", use="maybe")
    result = runner.invoke(app, ["calibrate", "--from", str(root), "--label-only",
                                 "--accept-labels", str(csv_path)])  # fmt: skip
    assert result.exit_code == 2 and "use must be yes or no, not 'maybe'" in result.output
    _edit(csv_path, "4.000mm/99", use="yes", x_px="160", y_px="120", radius_px="20")
    result = runner.invoke(app, ["calibrate", "--from", str(root), "--model", "lut",
                                 "--mm-per-pixel", str(RENDER_MM_PER_PX), "--accept-labels",
                                 str(csv_path), "--out", str(tmp_path / "w.npz")])  # fmt: skip
    assert result.exit_code == 0, result.output
    with np.load(root / "4.000mm" / "99" / "label.npz") as label:
        assert label["center"].tolist() == [160.0, 120.0] and label["radius"].tolist() == [20.0]
    reviewed = len(csv_path.read_text().splitlines()) - 1  # every row is use: yes
    assert f"wrote {reviewed} label.npz" in result.output
    assert f"{reviewed} labelled by hand" in result.output


def _camera_cell(tmp_path, frames):
    """The simulated cell with a GelSight Mini that reads ``frames`` from a folder."""
    import cv2
    import yaml

    from tests.conftest import SIM_CELL

    folder = tmp_path / "camera"
    folder.mkdir()
    for n, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"{n:06d}.png"), frame[:, :, ::-1])
    doc = yaml.safe_load(SIM_CELL.read_text())
    doc["name"] = "camera"
    doc["sensor"] = {"plugin": "gelsight_mini",
                     "params": {"source": str(folder), "crop_fraction": 0.0,
                                "background_frames": 4}}  # fmt: skip
    path = tmp_path / "camera.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_calibrate_collect_takes_the_background_then_each_press_into_the_sdk_layout(
    other_sensor_presses, tmp_path
):
    from plugins.estimator.calibration_folder import read_folder

    source = read_folder(other_sensor_presses)
    frames = [source.background] * 4 + [p.image for p in source.presses[:3]]
    cell = _camera_cell(tmp_path, frames)
    out = tmp_path / "collected"
    args = ["calibrate", "collect", "--cell", str(cell), "--ball-diameter-mm", "4",
            "--out", str(out), "--presses", "3", "--every", "0"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    collected = read_folder(out)
    assert [p.reldir for p in collected.presses] == ["4.000mm/0", "4.000mm/1", "4.000mm/2"]
    for taken, shown in zip(collected.presses, source.presses, strict=False):
        assert np.array_equal(taken.image, shown.image)
    assert np.abs(collected.background.astype(int) - source.background).max() <= 1
    again = CliRunner().invoke(app, args)  # never written over
    assert again.exit_code == 2 and "already there" in again.output


def test_calibrate_collect_refuses_the_simulated_sensor(tmp_path):
    from tests.conftest import SIM_CELL

    args = ["calibrate", "collect", "--cell", str(SIM_CELL), "--ball-diameter-mm", "4",
            "--out", str(tmp_path / "c")]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "renders connectors, not ball presses" in result.output


def test_the_cnn_is_fine_tuned_from_the_shipped_weights_not_overwritten(
    other_sensor_presses, tmp_path
):
    from plugins.estimator.calibration_folder import read_folder
    from plugins.estimator.folder_calibration import calibrate_folder
    from plugins.estimator.gradient_models import load_model

    before = _shipped_hashes()
    done = calibrate_folder(read_folder(other_sensor_presses), "cnn", RENDER_MM_PER_PX,
                            steps=3)  # fmt: skip
    assert done.identity.model == "cnn" and np.isfinite(done.identity.held_out_mae)
    shipped = load_model("cnn").net.state_dict()
    tuned = done.model.net.state_dict()
    moved = [k for k in shipped if not np.array_equal(shipped[k].numpy(), tuned[k].numpy())]
    assert moved  # three steps of Adam moved the weights ...
    assert all(shipped[k].shape == tuned[k].shape for k in shipped)  # ... of the same network
    assert _shipped_hashes() == before
