"""Recipes and cell configs: shipped files load, bad files fail with file, field and reason."""

from __future__ import annotations

import textwrap

import pytest
import yaml

from cell.errors import RecipeError
from cell.recipe import json_schemas, load_cell, load_recipe
from tests.conftest import CONNECTORS, SIM_CELL


def test_shipped_connectors_load_with_positive_clearance(recipes):
    assert {"usb_c", "lightning", "audio_jack", "usb_b", "hdmi_a", "m12_a", "rca"} <= set(recipes)
    usb = recipes["usb_c"]
    assert usb.peg.outline.width_mm == pytest.approx(8.25)
    assert usb.hole.opening.width_mm == pytest.approx(8.34)
    assert 0.0 < usb.clearance_mm() < 0.1
    for r in recipes.values():
        assert r.clearance_mm() > 0


def test_sim_cell_config_loads():
    cell = load_cell(SIM_CELL)
    assert cell.sensor.plugin == "taxim_sim" and cell.estimator.plugin == "touch2insert"


def _write(tmp_path, mutate) -> str:
    data = yaml.safe_load((CONNECTORS / "usb_c.yaml").read_text())
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


BAD_RECIPES = [
    (
        "unknown key",
        lambda d: d["process"].update(z_thresh=0.3),
        ["process.z_thresh", "unknown key"],
    ),
    (
        "wrong type",
        lambda d: d["process"].update(force_limit_n="strong"),
        ["process.force_limit_n", "valid number"],
    ),
    ("missing field", lambda d: d["hole"].pop("depth_mm"), ["hole.depth_mm", "missing"]),
    (
        "peg larger than hole",
        lambda d: d["peg"]["outline"].update(width_mm=8.5),
        ["does not fit inside hole.opening"],
    ),
    (
        "feature outside outline",
        lambda d: d["peg"]["features"][0].update(center_mm=[3.5, 0.0]),
        ["peg.features[0]", "outside peg.outline"],
    ),
    (
        "larger than the field of view",
        lambda d: (
            d["peg"]["outline"].update(width_mm=19.5),
            d["hole"]["opening"].update(width_mm=19.6),
        ),
        ["larger than the sensor's field of view"],
    ),
    (
        "drawn away from the part's origin",
        lambda d: (
            d["peg"]["outline"].update(center_mm=[8.0, 0.0]),
            d["hole"]["opening"].update(center_mm=[8.0, 0.0]),
            d["peg"].pop("features", None),
            d["hole"].pop("features", None),
        ),
        ["peg.outline reaches 12.", "a touch is centred on it", "about the part's axis"],
    ),
    ("bad symmetry", lambda d: d.update(symmetry_deg=70), ["symmetry_deg", "divides 360"]),
    (
        "symmetry disagrees with the drawing",
        lambda d: d.update(symmetry_deg=90),
        ["symmetry_deg: declared 90", "has symmetry 180° (order 2)", "symmetry_deg: 180"],
    ),
    (
        "negative chamfer",
        lambda d: d["hole"].update(chamfer_mm=-0.1),
        ["hole.chamfer_mm", "greater than or equal to 0"],
    ),
    (
        "unknown shape",
        lambda d: d["peg"].update(outline={"shape": "hexagon", "size_mm": 3}),
        ["peg.outline", "hexagon"],
    ),
]


@pytest.mark.parametrize("label,mutate,expected", BAD_RECIPES, ids=[b[0] for b in BAD_RECIPES])
def test_bad_recipe_error_names_file_field_and_expectation(tmp_path, label, mutate, expected):
    path = _write(tmp_path, mutate)
    with pytest.raises(RecipeError) as exc:
        load_recipe(path)
    message = str(exc.value)
    assert path in message
    for fragment in expected:
        assert fragment in message, f"{label}: {fragment!r} not in {message!r}"


def test_not_yaml_and_not_mapping_are_clear_errors(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    with pytest.raises(RecipeError, match="not valid YAML"):
        load_recipe(broken)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("42\n")
    with pytest.raises(RecipeError, match="expected a mapping"):
        load_recipe(scalar)
    with pytest.raises(RecipeError, match="cannot read"):
        load_recipe(tmp_path / "missing.yaml")


def test_polygon_shape_makes_a_new_connector_without_code(tmp_path):
    text = textwrap.dedent("""
        name: d_key
        symmetry_deg: none
        peg:
          outline: {shape: polygon, points_mm: [[-2, -1], [2, -1], [2, 0.5], [1.5, 1], [-2, 1]]}
        hole:
          opening:
            shape: polygon
            points_mm: [[-2.1, -1.1], [2.1, -1.1], [2.1, 0.55], [1.55, 1.1], [-2.1, 1.1]]
          chamfer_mm: 0.2
          depth_mm: 5
        process: {insertion_depth_mm: 4, force_limit_n: 10}
    """)
    path = tmp_path / "d_key.yaml"
    path.write_text(text)
    recipe = load_recipe(path)
    assert recipe.symmetry_deg == "none"
    assert recipe.clearance_mm() > 0.04


def test_cell_config_unknown_role_key_is_rejected(tmp_path):
    data = yaml.safe_load(SIM_CELL.read_text())
    data["camera"] = {"plugin": "x"}
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RecipeError, match="camera: unknown key"):
        load_cell(path)


def test_json_schema_lists_both_file_kinds():
    schemas = json_schemas()
    assert "peg" in schemas["connector_recipe"]["properties"]
    assert "frames" in schemas["cell_config"]["properties"]


@pytest.mark.parametrize(
    "edit,fragment",
    [
        ("  force_limit_n: 20.0", "  force_limit_n: .inf"),
        ("  insertion_force_n: 10.0", "  insertion_force_n: 500"),
        ("  approach_height_mm: 5.0", "  approach_height_mm: true"),
        ("  press_depth_mm: 0.8", '  press_depth_mm: "0.8"'),
        ("  icp_init_step_deg: 10", "  icp_init_step_deg: 1e-6"),
        ("  depth_mm: 6.8", "  depth_mm: 1.0e+308"),
        ("name: usb_c", "name: ../../escape"),
        ("name: usb_c", "name: a/b"),
        ("  insertion_force_n: 10.0", "  insertion_force_n: 25.0"),
    ],
)
def test_absurd_recipe_values_are_refused_with_the_field_named(tmp_path, edit, fragment):
    from cell.errors import RecipeError

    text = (CONNECTORS / "usb_c.yaml").read_text()
    assert edit in text
    path = tmp_path / "r.yaml"
    path.write_text(text.replace(edit, fragment, 1))
    with pytest.raises(RecipeError) as err:
        load_recipe(path)
    message = str(err.value)
    assert str(path) in message and message.count("\n") < 8
    field = fragment.split(":")[0].strip()
    assert field in message or "force_limit_n" in message, message


@pytest.mark.parametrize(
    "raw,fragment",
    [
        (b"name: x\nname: y\n", "duplicate key 'name' (first on line 1)"),
        (b"a: " + b"[" * 500 + b"]" * 500, "nested deeper than"),
        (b"name: caf\xe9\n", "not UTF-8 text (byte 9"),
        (
            b"a: &a [x,x,x,x,x,x,x,x,x]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
            + b"".join(f"{c}: &{c} [{','.join(['*' + p] * 9)}]\n".encode()
                       for p, c in zip("bcdefgh", "cdefghi", strict=True)),
            "expands to more than 100000 values",
        ),
    ],
)  # fmt: skip
def test_hostile_yaml_is_refused_in_one_short_message(tmp_path, raw, fragment):
    from cell.errors import RecipeError

    path = tmp_path / "hostile.yaml"
    path.write_bytes(raw)
    with pytest.raises(RecipeError) as err:
        load_recipe(path)
    assert fragment in str(err.value) and len(str(err.value)) < 600, str(err.value)
    assert str(path) in str(err.value)


def test_a_safe_height_below_the_recipes_approach_height_is_refused_naming_both(tmp_path):
    from cell.runner import Runner
    from tests.helpers import recipe_copy, write_yaml

    cell = yaml.safe_load(SIM_CELL.read_text())
    cell["frames"]["safe_height_mm"] = 8.0
    cell_path = write_yaml(tmp_path / "low.yaml", cell)
    recipe = recipe_copy(tmp_path, approach_height_mm=10.0)
    with pytest.raises(RecipeError) as err:
        Runner(recipe, cell_path, log_dir=tmp_path / "logs")
    message = str(err.value)
    assert "low.yaml: frames.safe_height_mm (8 mm) must be above" in message
    assert "usb_c.yaml: process.approach_height_mm (10 mm)" in message
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())
