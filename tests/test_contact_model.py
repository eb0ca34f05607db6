"""The quasi-static insertion model: capture, chamfer guidance, jamming."""

from __future__ import annotations

import pytest

from cell.geometry import SE2
from plugins.robot.contact_model import ContactParams, rotation_tolerance_deg, simulate_insertion


def test_centred_peg_inserts_to_depth(recipes):
    out = simulate_insertion(recipes["usb_c"], SE2())
    assert out.success and out.depth_reached_mm == pytest.approx(6.2)
    assert out.max_force_n <= recipes["usb_c"].process.force_limit_n


def test_offset_inside_the_chamfer_is_guided_in(recipes):
    out = simulate_insertion(recipes["usb_c"], SE2(0.18, 0.1, 0.0))
    assert out.success
    assert out.detail["lateral_correction_mm"] > 0.1  # the chamfer had to move it


def test_offset_outside_the_chamfer_misses(recipes):
    out = simulate_insertion(recipes["usb_c"], SE2(0.45, 0.0, 0.0))
    assert not out.success and "missed the chamfer" in out.cause


def test_rotation_beyond_tolerance_jams(recipes):
    recipe = recipes["usb_c"]
    tol = rotation_tolerance_deg(recipe)
    assert 0.5 < tol < 3.0
    assert simulate_insertion(recipe, SE2(0, 0, tol * 0.9)).success
    out = simulate_insertion(recipe, SE2(0, 0, tol + 3.0))
    assert not out.success and "jammed" in out.cause


def test_symmetric_twin_rotation_inserts(recipes):
    assert simulate_insertion(recipes["lightning"], SE2(0.05, 0, 180.2)).success


def test_round_peg_ignores_rotation(recipes):
    assert simulate_insertion(recipes["audio_jack"], SE2(0.1, 0, 137.0)).success


def test_high_friction_wedges_on_the_chamfer(recipes):
    out = simulate_insertion(recipes["usb_c"], SE2(0.15, 0, 0), ContactParams(friction=1.2))
    assert not out.success and "wedged" in out.cause


def test_shallow_tilt_wedges_per_whitney(recipes):
    soft_tilt = ContactParams(tilt_stiffness_nmm_per_rad=2.0, compliance_center_mm=40.0)
    out = simulate_insertion(recipes["usb_c"], SE2(0.15, 0.05, 0), soft_tilt)
    assert not out.success and "wedged at" in out.cause
