"""The out-of-domain gate: frames like the calibration's pass; another sensor's background,
colours the calibration never showed, and a frame without contact are refused with the
reason. Poses are a development set (never the benchmark grid)."""

from __future__ import annotations

import json

import pytest

from bench.datasets import POSE_SETS, touch_dataset
from bench.other_sensor import OTHER_SENSOR, SensorTransform, transformed_dataset
from cell.geometry import SE2
from plugins.estimator.domain_gate import domain_problems
from plugins.estimator.gradient_models import WEIGHTS_DIR
from plugins.estimator.photometric import match_illumination

#: same background, same LEDs' mixing, a stiffer gel's stronger shading
CONTRAST_ONLY = SensorTransform(gain=(1.0, 1.0, 1.0), offset=0.0, vignetting=0.0,
                                mixing=((1, 0, 0), (0, 1, 0), (0, 0, 1)), contrast=1.6,
                                pixel_sigma=0.0)  # fmt: skip


@pytest.fixture(scope="module")
def domain():
    return json.loads((WEIGHTS_DIR / "cnn.json").read_text())["frames"]


@pytest.fixture(scope="module")
def touches(recipes):
    poses = POSE_SETS["random"](77, 4)
    return {name: touch_dataset(recipes[name], poses, 77) for name in ("usb_c", "audio_jack")}


def _problems(domain, ds) -> list[list[str]]:
    bg = ds.background().image
    out = []
    for i in range(len(ds.poses)):
        touches = [(f.kind, match_illumination(f.image, bg)) for f in ds.frames(i)]
        out.append(domain_problems(domain, touches, bg))
    return out


def test_the_simulated_minis_own_touches_pass(domain, touches):
    for ds in touches.values():
        assert _problems(domain, ds) == [[]] * len(ds.poses)


def test_another_sensors_touches_are_refused_naming_its_background(domain, touches):
    for ds in touches.values():
        for found in _problems(domain, transformed_dataset(ds, OTHER_SENSOR)):
            assert any("background's B brightness" in p for p in found), found


def test_colours_the_calibration_never_showed_are_refused_on_the_same_background(domain, touches):
    refused = [p for ds in touches.values()
               for p in _problems(domain, transformed_dataset(ds, CONTRAST_ONLY))]  # fmt: skip
    assert all(refused), refused
    assert all(any("colours the calibration's presses never showed" in p for p in found)
               for found in refused)  # fmt: skip
    assert not any("background" in p for found in refused for p in found)


def test_a_frame_without_contact_is_refused_as_too_light(domain, touches):
    ds = touches["usb_c"]
    bg = ds.background().image
    found = domain_problems(domain, [("hole", bg.copy())], bg)
    assert found == [found[0]] and "no contact, or too light a press" in found[0]


def test_colours_near_the_border_where_no_press_was_centred_are_not_counted(domain, recipes):
    # a development pose (never the grid): the RJ45 opening's wall runs 20 px from the view's
    # bottom edge, where the sensor answers its slopes with colours no ball press showed
    ds = touch_dataset(recipes["rj45"], [SE2(3.61, 2.35, 0.0)], 81)
    bg = ds.background().image
    hole = match_illumination(ds.frames(0)[1].image, bg)
    assert domain["press_centre_box_px"][1] < hole.shape[0] - 30
    assert domain_problems(domain, [("hole", hole)], bg) == []
    whole_frame = {k: v for k, v in domain.items() if k != "press_centre_box_px"}
    (problem,) = domain_problems(whole_frame, [("hole", hole)], bg)
    assert "colours the calibration's presses never showed" in problem


def test_a_hole_frames_steep_walls_do_not_refuse_the_sensor_its_peg_touch_shows_to_be_known(
    domain, recipes
):
    # a development pose (never the grid): the USB-C opening's walls, steeper than a ball's
    # slopes, lie inside the presses' box; alone they show more unseen colours than the
    # tolerance, pooled with the same sensor's peg touch they do not
    ds = touch_dataset(recipes["usb_c"], [SE2(2.50, 3.05, 359.9)], 77)
    bg = ds.background().image
    peg, hole = [(f.kind, match_illumination(f.image, bg)) for f in ds.frames(0)]
    (alone,) = domain_problems(domain, [hole], bg)
    assert "(hole " in alone and "colours the calibration's presses never showed" in alone
    assert domain_problems(domain, [peg, hole], bg) == []
