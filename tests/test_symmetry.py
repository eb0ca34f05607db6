"""Symmetry from the drawing, the shapes recipes may draw, and the process derived from them."""

from __future__ import annotations

import textwrap

import pytest

from cell import geometry
from cell.errors import RecipeError
from cell.recipe import load_recipe
from cell.symmetry import (
    Symmetry,
    near_twin_turns,
    overlap_deficit,
    symmetry_of,
    tolerance_for_clearance,
)


def test_each_shipped_connector_has_the_symmetry_of_its_drawing(recipes):
    expected = {
        "audio_jack": 0,
        "rca": 0,
        "usb_c": 2,
        "lightning": 2,
        "square_drive": 4,
        "hex_bit": 6,
        "usb_b": 1,
        "hdmi_a": 1,
        "rj45": 1,
        "m12_a": 1,
    }
    assert {n: recipes[n].symmetry.order for n in expected} == expected


@pytest.mark.parametrize(
    "shape,order",
    [
        (geometry.circle(5.0), 0),
        (geometry.rectangle(4.0, 4.0), 4),
        (geometry.rectangle(6.0, 2.0), 2),
        (geometry.polygon([(0, 3), (-2.598, -1.5), (2.598, -1.5)]), 3),
        (geometry.circle(5.0).difference(geometry.place(geometry.rectangle(1, 1), (0, 2.3), 0)), 1),
    ],
    ids=["circle", "square", "slot", "triangle", "keyed circle"],
)
def test_symmetry_order_is_found_from_the_outline(shape, order):
    assert symmetry_of([shape], 0.01).order == order


def test_an_asymmetry_smaller_than_half_the_clearance_is_no_asymmetry():
    nick = geometry.rectangle(6.0, 2.0).difference(
        geometry.place(geometry.rectangle(0.04, 0.04), (3.0, 1.0), 45.0)
    )
    assert symmetry_of([nick], tolerance_for_clearance(0.1)).order == 2
    assert symmetry_of([nick], tolerance_for_clearance(0.01)).order == 1


def test_a_near_twin_is_a_turn_the_drawing_nearly_repeats_under_but_does_not_allow():
    slot = geometry.rectangle(6.0, 2.0)
    tabbed = slot.union(geometry.place(geometry.rectangle(1.0, 0.4), (0.0, 1.1), 0.0))
    assert overlap_deficit(slot, 180.0) == pytest.approx(0.0, abs=1e-9)
    assert overlap_deficit(tabbed, 180.0) == pytest.approx(
        0.3 / 12.3, rel=1e-6
    )  # 0.3 mm of it sticks out
    assert near_twin_turns([tabbed], Symmetry(1), 0.1) == (180.0,)
    assert near_twin_turns([tabbed], Symmetry(1), 0.01) == ()  # the tab is too big a change
    assert near_twin_turns([slot], Symmetry(2), 0.1) == ()  # a turn it allows is a twin
    square = geometry.rectangle(4.0, 4.0).union(
        geometry.place(geometry.rectangle(0.5, 0.2), (0.0, 2.05), 0.0)
    )
    assert near_twin_turns([square], Symmetry(1), 0.1) == (-90.0, 90.0, 180.0)
    assert near_twin_turns([geometry.circle(3.0)], Symmetry(0), 0.1) == ()


def test_symmetry_residual_and_recipe_values():
    assert Symmetry(4).residual_deg(93.0) == pytest.approx(3.0)
    assert Symmetry(1).residual_deg(181.0) == pytest.approx(179.0)
    assert Symmetry(0).residual_deg(77.0) == 0.0
    assert Symmetry.from_recipe_value(120) == Symmetry(3)
    assert Symmetry.from_recipe_value("round") == Symmetry.from_recipe_value(360) == Symmetry(0)
    assert Symmetry(1).as_recipe_value() == "none" and Symmetry(6).label() == "60° (order 6)"
    with pytest.raises(ValueError, match="does not divide"):
        Symmetry.from_recipe_value(70)


def _recipe(tmp_path, text: str):
    path = tmp_path / "part.yaml"
    path.write_text(textwrap.dedent(text))
    return load_recipe(path)


KEYED = """
    name: keyed
    peg:
      outline:
        shape: composite
        union: [{shape: circle, diameter_mm: 6.0}]
        subtract: [{shape: rectangle, width_mm: 1.2, height_mm: 1.2, center_mm: [0.0, 2.8]}]
    hole:
      opening:
        shape: composite
        union: [{shape: circle, diameter_mm: 6.2}]
        subtract: [{shape: rectangle, width_mm: 1.0, height_mm: 1.0, center_mm: [0.0, 3.0]}]
      chamfer_mm: 0.2
      depth_mm: 6.0
"""


def test_a_keyed_round_part_declared_round_is_rejected_naming_the_field(tmp_path):
    assert _recipe(tmp_path, KEYED).symmetry == Symmetry(1)
    with pytest.raises(RecipeError) as exc:
        _recipe(tmp_path, KEYED + "    symmetry_deg: 360\n")
    message = str(exc.value)
    assert "symmetry_deg: declared 360 (round)" in message
    assert "has symmetry none" in message and "write symmetry_deg: 'none'" in message


def test_a_recipe_without_a_process_block_gets_defaults_from_its_drawing(tmp_path):
    recipe = _recipe(tmp_path, KEYED)
    proc = recipe.process
    assert proc.insertion_depth_mm == pytest.approx(5.4)  # depth less a tenth
    assert proc.force_limit_n == pytest.approx(15.0)  # twice 4 N, at least 15 N
    assert proc.press_depth_mm == pytest.approx(0.8)
    assert proc.z_threshold_mm == pytest.approx(0.3)
    assert proc.icp_init_step_deg == pytest.approx(10.0)
    square = _recipe(
        tmp_path,
        """
        name: gear
        peg: {outline: {shape: polygon, points_mm: [[3, 0], [0, 3], [-3, 0], [0, -3]]}}
        hole:
          opening: {shape: polygon, points_mm: [[3.1, 0], [0, 3.1], [-3.1, 0], [0, -3.1]]}
          chamfer_mm: 0.2
          depth_mm: 3.0
          features:
            - {name: post, kind: boss, shape: {shape: circle, diameter_mm: 0.5}, depth_mm: 0.6}
        process: {insertion_force_n: 12.0, icp_init_step_deg: 5}
        """,
    )
    assert square.symmetry == Symmetry(4)
    assert square.process.press_depth_mm == pytest.approx(0.45)  # the gel stays off the post
    assert square.process.force_limit_n == pytest.approx(24.0)
    assert square.process.icp_init_step_deg == 5  # written values stand


def test_ring_composite_and_holed_polygon_shapes(tmp_path):
    recipes_dir = tmp_path
    ring = _recipe(
        recipes_dir,
        """
        name: coax
        peg:
          outline:
            shape: composite
            union:
              - {shape: ring, outer_diameter_mm: 6.0, inner_diameter_mm: 4.6}
              - {shape: circle, diameter_mm: 1.5}
        hole:
          opening:
            shape: composite
            union:
              - {shape: ring, outer_diameter_mm: 6.3, inner_diameter_mm: 4.3}
              - {shape: circle, diameter_mm: 1.8}
          chamfer_mm: 0.2
          depth_mm: 5.0
        """,
    )
    assert ring.symmetry.round and ring.peg.outline_polygon().geom_type == "MultiPolygon"
    assert ring.clearance_mm() == pytest.approx(0.15, abs=1e-3)
    holed = _recipe(
        recipes_dir,
        """
        name: frame
        peg:
          outline:
            shape: polygon
            points_mm: [[-3, -2], [3, -2], [3, 2], [-3, 2]]
            holes_mm: [[[-1, -1], [1, -1], [1, 1], [-1, 1]]]
        hole: {opening: {shape: rectangle, width_mm: 6.2, height_mm: 4.2}, chamfer_mm: 0.2,
               depth_mm: 5.0}
        """,
    )
    assert holed.peg.outline_polygon().area == pytest.approx(24 - 4)
    with pytest.raises(RecipeError, match="inner_diameter_mm 7.0 must be below"):
        _recipe(
            recipes_dir,
            """
            name: bad
            peg: {outline: {shape: ring, outer_diameter_mm: 6.0, inner_diameter_mm: 7.0}}
            hole: {opening: {shape: circle, diameter_mm: 6.5}, chamfer_mm: 0.2, depth_mm: 5}
            """,
        )
    with pytest.raises(RecipeError, match="composite shape is empty"):
        _recipe(
            recipes_dir,
            """
            name: bad
            peg:
              outline:
                shape: composite
                union: [{shape: circle, diameter_mm: 2}]
                subtract: [{shape: circle, diameter_mm: 3}]
            hole: {opening: {shape: circle, diameter_mm: 6.5}, chamfer_mm: 0.2, depth_mm: 5}
            """,
        )


def test_touching_pieces_of_a_composite_merge_into_one_outline(recipes):
    rj45 = recipes["rj45"]  # a latch tab that meets the body at y = -3.425 (0.1 + 0.2 ≠ 0.3)
    assert rj45.hole.opening_polygon().geom_type == "Polygon"
    assert rj45.clearance_mm() == pytest.approx(0.11, abs=1e-3)
