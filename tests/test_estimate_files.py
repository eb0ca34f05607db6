"""``cell estimate``: image files give the estimate the cell logged for the same frames, bit
for bit; files that cannot be frames are one error naming the file."""

from __future__ import annotations

import json

import cv2
import pytest
from typer.testing import CliRunner

from cell.cli import app
from tests.conftest import SIM_CELL


@pytest.fixture(scope="module")
def logged_frames_as_files(tmp_path_factory):
    """One simulated cycle of usb_c; its logged frames written as PNG files, and the
    logged estimate."""
    from cell.logs import topics
    from cell.logs.read import read_log
    from cell.logs.replay import logged_frames

    folder = tmp_path_factory.mktemp("estimate")
    result = CliRunner().invoke(app, ["run", "usb_c", "--cycles", "1", "--seed", "3",
                                      "--log-dir", str(folder / "logs")])  # fmt: skip
    assert result.exit_code in (0, 1), result.output
    log = read_log(next((folder / "logs").glob("*.mcap")))
    files = {}
    for kind, frame in logged_frames(log).items():
        files[kind] = folder / f"{kind}.png"
        cv2.imwrite(str(files[kind]), frame.image[:, :, ::-1])
    return files, log.topic(topics.ESTIMATE)[-1].json()


def _estimate(files, *extra):
    args = [
        "estimate",
        "--recipe",
        "usb_c",
        "--cell",
        str(SIM_CELL),
        "--peg",
        str(files["peg"]),
        "--hole",
        str(files["hole"]),
        "--background",
        str(files["background"]),
        *extra,
    ]
    return CliRunner().invoke(app, args)  # fmt: skip


def test_cell_estimate_on_the_logged_frames_is_the_logged_estimate(logged_frames_as_files):
    files, logged = logged_frames_as_files
    result = _estimate(files, "--json")
    assert result.exit_code in (0, 1), result.output
    doc = json.loads(result.stdout)
    assert doc["T_sp_sh"] == logged["T_sp_sh"]  # bit for bit: the same floats
    assert doc["confidence"] == logged["confidence"] and doc["margin"] == logged["margin"]
    assert doc["scale_from"] == "sensor taxim_sim" and doc["mm_per_pixel"] == 18.88 / 320
    assert (result.exit_code == 1) == (doc["cell_would"] == "re-touch")


def test_a_report_holds_the_estimate_and_the_overlay(logged_frames_as_files, tmp_path):
    files, logged = logged_frames_as_files
    result = _estimate(files, "--report", str(tmp_path / "report"))
    assert result.exit_code in (0, 1), result.output
    doc = json.loads((tmp_path / "report" / "estimate.json").read_text())
    assert doc["T_sp_sh"] == logged["T_sp_sh"]
    overlay = cv2.imread(str(tmp_path / "report" / "overlay.png"))
    hole = cv2.imread(str(files["hole"]))
    assert overlay.shape == hole.shape and (overlay != hole).any(axis=2).sum() > 500


def test_a_missing_or_unreadable_frame_is_one_error_naming_it(logged_frames_as_files, tmp_path):
    files, _ = logged_frames_as_files
    missing = {**files, "hole": tmp_path / "nope.png"}
    result = _estimate(missing)
    assert result.exit_code == 2 and "nope.png: no such image" in result.output
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG but not really")
    result = _estimate({**files, "peg": junk})
    assert result.exit_code == 2 and "junk.png: not an image" in result.output


def test_frames_of_different_sizes_are_refused(logged_frames_as_files, tmp_path):
    files, _ = logged_frames_as_files
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.imread(str(files["hole"]))[:200])
    result = _estimate({**files, "hole": small})
    assert result.exit_code == 2 and "must be one size" in result.output
    assert "small.png 320×200" in result.output


def _written(files, folder, change) -> dict:
    """The three frames, each passed through ``change`` (BGR image -> BGR image), as files."""
    out = {}
    for kind, path in files.items():
        out[kind] = folder / f"{kind}.png"
        cv2.imwrite(str(out[kind]), change(cv2.imread(str(path))))
    return out


def test_frames_of_another_size_than_the_sensors_are_refused_unless_scaled(
    logged_frames_as_files, tmp_path
):
    files, logged = logged_frames_as_files
    big = _written(files, tmp_path, lambda im: cv2.resize(im, (640, 480)))  # same view, 2× px
    result = _estimate(big)
    assert result.exit_code == 2, result.output
    assert "peg.png: 640×480 px" in result.output and "320×240 px at 0.059" in result.output
    assert "--mm-per-pixel" in result.output
    result = _estimate(big, "--mm-per-pixel", str(18.88 / 640), "--json")
    assert result.exit_code in (0, 1), result.output
    doc = json.loads(result.stdout)  # the same hole, at the frames' own pixel size
    found, truth = doc["T_sp_sh"], logged["T_sp_sh"]
    assert abs(found["x_mm"] - truth["x_mm"]) < 0.1 and abs(found["y_mm"] - truth["y_mm"]) < 0.1


def test_grey_frames_are_refused_naming_them(logged_frames_as_files, tmp_path):
    files, _ = logged_frames_as_files
    grey = _written(files, tmp_path, lambda im: cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))
    result = _estimate(grey)
    assert result.exit_code == 2, result.output
    assert "the peg, hole, background frames are grey" in result.output
    only_hole = {**files, "hole": grey["hole"]}
    result = _estimate(only_hole)
    assert result.exit_code == 2 and "the hole frame is grey" in result.output


def test_a_session_the_camera_recorded_replays_to_the_logged_estimate(
    logged_frames_as_files, tmp_path, recipes
):
    from cell.contracts import PluginContext
    from plugins.sensor.gelsight_mini import GelSightMini

    files, logged = logged_frames_as_files
    camera = tmp_path / "camera"
    camera.mkdir()
    for n, kind in enumerate(["background", "background", "peg", "hole"]):
        (camera / f"{n:06d}.png").write_bytes(files[kind].read_bytes())
    params = {"source": str(camera), "crop_fraction": 0.0, "background_frames": 2,
              "mm_per_pixel": 18.88 / 320, "record": str(tmp_path / "sessions")}  # fmt: skip
    sensor = GelSightMini(params, PluginContext(recipes["usb_c"], 0))
    sensor.connect()
    sensor.background(), sensor.capture("peg"), sensor.capture("hole")
    sensor.close()
    (session,) = (tmp_path / "sessions").iterdir()
    assert sorted(p.name for p in session.iterdir()) == [
        "000000-background.png",
        "000001-peg.png",
        "000002-hole.png",
        "session.json",
    ]
    result = CliRunner().invoke(app, ["replay", str(session), "--cell", str(SIM_CELL), "--json"])
    assert result.exit_code == 0, result.output
    (row,) = [json.loads(line) for line in result.stdout.splitlines()]
    assert row["T_sp_sh"] == logged["T_sp_sh"] and row["hole"].endswith("000002-hole.png")
    mixed = CliRunner().invoke(app, ["replay", str(session), str(files["peg"])])
    assert mixed.exit_code == 2 and "not both" in mixed.output
