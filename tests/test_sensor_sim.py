"""The simulated GelSight Mini: scale, contact location, ground truth, noise determinism."""

from __future__ import annotations

import numpy as np
import pytest

from cell.geometry import SE2
from plugins.sensor.heightmap import part_height_map
from plugins.sensor.noise import NoiseModel
from plugins.sensor.taxim_sensor import HEIGHT_PX, MM_PER_PIXEL, WIDTH_PX, render

SHAPE = (HEIGHT_PX, WIDTH_PX)


def test_scale_is_the_minis_field_of_view():
    assert MM_PER_PIXEL == pytest.approx(0.059, abs=0.001)
    assert WIDTH_PX * MM_PER_PIXEL == pytest.approx(18.88, abs=0.01)
    assert HEIGHT_PX * MM_PER_PIXEL == pytest.approx(14.16, abs=0.01)


def _centroid_px(weights: np.ndarray) -> tuple[float, float]:
    rows, cols = np.mgrid[0 : weights.shape[0], 0 : weights.shape[1]]
    w = weights / weights.sum()
    return float((cols * w).sum()), float((rows * w).sum())


@pytest.mark.parametrize("pose", [SE2(2.37, -1.61, 0.0), SE2(-3.2, 2.05, 30.0)])
def test_rendered_contact_lands_on_the_commanded_pose_within_one_pixel(recipes, pose):
    recipe = recipes["audio_jack"]  # round: its contact centroid is its pose
    image, gel, mask = render(part_height_map(recipe, "peg", pose, SHAPE, MM_PER_PIXEL), 0.8)
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    expect_col = pose.x_mm / MM_PER_PIXEL + (WIDTH_PX - 1) / 2
    expect_row = pose.y_mm / MM_PER_PIXEL + (HEIGHT_PX - 1) / 2
    col, row = _centroid_px(mask.astype(float))
    assert abs(col - expect_col) < 1.0 and abs(row - expect_row) < 1.0
    # the contact is also where the rendered image changed most
    col_i, row_i = _centroid_px(np.clip(gel - 0.4, 0, None))
    assert abs(col_i - expect_col) < 1.0 and abs(row_i - expect_row) < 1.0


def test_contact_area_matches_the_peg_cross_section(recipes):
    recipe = recipes["usb_c"]
    _, gel, _ = render(part_height_map(recipe, "peg", SE2(), SHAPE, MM_PER_PIXEL), 0.8)
    pressed_mm2 = (gel > 0.4).sum() * MM_PER_PIXEL**2
    outline = recipe.peg.outline_polygon()
    ring = outline.area - recipe.peg.features[0].to_polygon().area
    # the gel bridges part of the 1 mm slot, never much beyond the outline
    assert ring < pressed_mm2 < outline.buffer(0.2).area


def test_hole_face_is_pressed_and_opening_is_not(recipes):
    recipe = recipes["usb_c"]
    _, gel, _ = render(part_height_map(recipe, "hole", SE2(), SHAPE, MM_PER_PIXEL), 0.8)
    assert gel[10, 10] == pytest.approx(0.8, abs=0.01)  # housing face far from the opening
    assert gel[HEIGHT_PX // 2, WIDTH_PX // 2] < 0.5  # inside the opening


def test_noise_is_seeded():
    img = np.full((4, 4, 3), 100, np.uint8)
    a = NoiseModel(2.0, 0.01, 0.01, np.random.default_rng(1)).apply(img)
    b = NoiseModel(2.0, 0.01, 0.01, np.random.default_rng(1)).apply(img)
    c = NoiseModel(2.0, 0.01, 0.01, np.random.default_rng(2)).apply(img)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


RENDER_ONE = """
import sys
import numpy as np
from plugins.sensor.taxim_sensor import HEIGHT_PX, WIDTH_PX, render
yy, xx = np.mgrid[:HEIGHT_PX, :WIDTH_PX]
image, gel, _ = render(np.where((xx - 160) ** 2 + (yy - 120) ** 2 < 900, 0.0, 2.0), 0.5)
np.savez(sys.argv[1], image=image, gel=gel)
"""


def test_frames_from_cached_compiled_kernels_are_identical_to_freshly_compiled_ones(tmp_path):
    import os
    import subprocess
    import sys

    from tests.conftest import ROOT

    def frame(name: str, cache: str) -> dict:
        env = {**os.environ, "TOUCH2INSERT_JAX_CACHE": cache}
        out = tmp_path / f"{name}.npz"
        subprocess.run([sys.executable, "-c", RENDER_ONE, str(out)], cwd=ROOT, env=env,
                       check=True, timeout=300)  # fmt: skip
        return dict(np.load(out))

    cache = tmp_path / "jax"
    cold = frame("cold", str(cache))  # compiles and writes the cache
    assert any(cache.iterdir()), "nothing was cached"
    warm = frame("warm", str(cache))  # loads the compiled kernels
    for key in ("image", "gel"):
        assert np.array_equal(cold[key], warm[key]), key


def test_one_renderer_per_size_however_the_size_is_passed():
    from plugins.sensor.taxim_sensor import taxim_renderer

    assert taxim_renderer() is taxim_renderer(HEIGHT_PX, WIDTH_PX, MM_PER_PIXEL)
    assert taxim_renderer() is taxim_renderer(height=HEIGHT_PX, width=float(WIDTH_PX))
