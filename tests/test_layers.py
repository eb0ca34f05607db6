"""The layers as a test: every import statement in the source (module level or inside a
function) is walked, and each layer may only import the layers below it.

    cell (the core: contracts, recipes, registry, sequence, runner, logs)
      ↑ plugins (sensors, robots, estimators, loggers, devices, simulators; found by entry point)
        ↑ bench (evaluation: renders with the simulator, runs estimators directly)
          ↑ cell.cli (argument handling and printing)
"""

from __future__ import annotations

import ast

import pytest

from tests.conftest import ROOT

#: layer of a module path prefix, most specific first
LAYERS = (("cell.cli", 3), ("bench", 2), ("plugins", 1), ("cell", 0))
NAMES = {0: "the core (cell)", 1: "plugins", 2: "bench", 3: "the CLI (cell.cli)"}


def _layer(module: str) -> int | None:
    for prefix, layer in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return layer
    return None  # the standard library or a dependency


def _module_name(path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path) -> list[tuple[int, str]]:
    """(line, imported module) of every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # ``from cell import cli`` imports the package cell.cli
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return found


def _violations(files) -> list[str]:
    """One line per import of a higher layer, for (path, module name) pairs."""
    bad = []
    for path, name in files:
        own = _layer(name)
        for line, module in _imports(path):
            target = _layer(module)
            if own is not None and target is not None and target > own:
                bad.append(f"{name}:{line}: {NAMES[own]} imports {module} ({NAMES[target]})")
    return bad


def _sources():
    files = [p for d in ("cell", "plugins", "bench") for p in sorted((ROOT / d).rglob("*.py"))]
    return [(p, _module_name(p)) for p in files]


def test_no_layer_imports_a_layer_above_it():
    assert _violations(_sources()) == []


def test_the_walk_sees_imports_inside_functions_and_names_the_offence(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import json\n"
        "from cell.geometry import SE2\n"
        "def f():\n"
        "    from plugins.sensor import taxim_sensor\n"
        "    import bench.doc\n"
    )
    assert _violations([(probe, "cell.probe")]) == [
        "cell.probe:4: the core (cell) imports plugins.sensor (plugins)",
        "cell.probe:4: the core (cell) imports plugins.sensor.taxim_sensor (plugins)",
        "cell.probe:5: the core (cell) imports bench.doc (bench)",
    ]
    assert _violations([(probe, "cell.cli.probe")]) == []  # the CLI may import every layer


@pytest.mark.parametrize(
    "module, layer",
    [("cell.cli.bench", 3), ("cell.cli", 3), ("bench.fuzz", 2), ("plugins.devices.melfa_mxt", 1),
     ("cell.runner", 0), ("cell", 0), ("cellular", None), ("numpy", None)],
)  # fmt: skip
def test_layers_are_matched_most_specific_first(module, layer):
    assert _layer(module) == layer


#: libraries that compute: the CLI hands work to the layers below and prints what comes back
NUMERICAL = ("numpy", "scipy", "shapely", "torch", "jax", "cv2", "pandas")


def _numerical_imports(files) -> list[str]:
    return [
        f"{name}:{line}: imports {module}"
        for path, name in files
        for line, module in _imports(path)
        if module.split(".")[0] in NUMERICAL
    ]


def test_the_cli_imports_no_numerical_library():
    cli = [(p, n) for p, n in _sources() if _layer(n) == 3]
    assert len(cli) >= 8  # the walk found the CLI's modules
    assert _numerical_imports(cli) == []


def test_the_numerical_import_check_names_the_offence(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    import numpy as np\n    from scipy.spatial import cKDTree\n")
    assert _numerical_imports([(probe, "cell.cli.probe")]) == [
        "cell.cli.probe:2: imports numpy",
        "cell.cli.probe:3: imports scipy.spatial",
        "cell.cli.probe:3: imports scipy.spatial.cKDTree",
    ]
