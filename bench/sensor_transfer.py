"""``cell bench sensor``: calibrating "another sensor" (bench/other_sensor.py) from its own
ball presses, and estimating on its touches with and without that calibration.

Three tables' worth in one:
- **calibration**: ``cell calibrate --from``'s pipeline on the other sensor's presses (SDK
  layout, labelled automatically): time, presses labelled and set aside, held-out gradient
  MAE, against the shipped model's MAE on the simulated Mini's own presses (its identity);
- **estimation**: Table I per connector for the shipped model on the simulated Mini, the
  shipped model on the other sensor (the domain gate should refuse), and the calibrated
  model on the other sensor. ``refused``: estimates the gate or the estimator refused;
  ``conf. wrong``: trusted yet more than 0.5 mm or 5° off.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from bench.datasets import TouchDataset
from bench.evaluation import Table, error_stats, estimation_errors
from bench.other_sensor import transformed_dataset, write_ball_presses
from cell.calibration import read_identity
from cell.contracts import PluginContext
from plugins.estimator.calibration_folder import CATALOG, read_folder
from plugins.estimator.folder_calibration import calibrate_folder
from plugins.estimator.gradient_models import WEIGHTS_DIR
from plugins.sensor.taxim_sensor import MM_PER_PIXEL

CALIBRATION_COLUMNS = ["model", "presses", "auto-labelled", "set aside", "seconds",
                       "held-out MAE", "shipped model's MAE (own sensor)", "ratio"]  # fmt: skip
ESTIMATION_COLUMNS = ["connector", "sensor", "model", "poses", "refused", "doubtful",
                      "conf. wrong", "trans mean", "trans p95", "rot mean", "rot p95"]  # fmt: skip


def calibrations(
    folder: Path,
    models: list[str],
    presses: int,
    seed: int,
    out: Path,
    log: Callable[[str], None] | None = None,
) -> tuple[Table, dict[str, Path]]:
    """Write the other sensor's presses (unless ``folder`` holds them), calibrate each model
    from them at the renders' true scale, and tabulate; returns the table and the weights."""
    if not (folder / CATALOG).is_file():
        write_ball_presses(folder, presses, seed)
    data = read_folder(folder)
    table = Table(f"Calibration of another sensor from {len(data.presses)} ball presses",
                  CALIBRATION_COLUMNS)  # fmt: skip
    weights: dict[str, Path] = {}
    for model in models:
        started = time.perf_counter()
        done = calibrate_folder(data, model, MM_PER_PIXEL, seed, log=log)
        seconds = time.perf_counter() - started
        weights[model] = out / f"other-sensor-{model}.npz"
        out.mkdir(parents=True, exist_ok=True)
        done.model.save(weights[model])
        done.identity.write(weights[model])
        own = read_identity(WEIGHTS_DIR / f"{model}.npz").held_out_mae
        mae = done.identity.held_out_mae
        table.rows.append({
            "model": model, "presses": len(data.presses),
            "auto-labelled": sum(p.source == "auto" for p in done.labelled),
            "set aside": len(done.unsure), "seconds": seconds, "held-out MAE": mae,
            "shipped model's MAE (own sensor)": own, "ratio": mae / own,
        })  # fmt: skip
    table.notes.append("MAE: mean |gradient − label| (px/px) over the held-out presses' contact "
                       "pixels; the shipped model's on 50 simulated-Mini presses it was not "
                       "trained on (plugins/estimator/weights/<model>.json)")  # fmt: skip
    return table, weights


def _estimator(recipe, model: str, weights: Path | None):
    from plugins.estimator.touch2insert import Touch2InsertEstimator

    params = {"calibration": str(weights)} if weights else {"gradient_model": model}
    return Touch2InsertEstimator(params, PluginContext(recipe, 0, None))


def estimation_rows(datasets: list[TouchDataset], models: list[str], weights: dict[str, Path],
                    progress: Callable[[], None] | None = None,
                    by_case: dict | None = None) -> Table:  # fmt: skip
    """Table I on the simulated Mini and the other sensor, shipped and calibrated models;
    ``by_case`` (if given) gathers each (sensor, model)'s pose errors over the connectors."""
    count = len(datasets[0].poses)
    table = Table(f"Estimation on another sensor: {count} poses per connector",
                  ESTIMATION_COLUMNS)  # fmt: skip
    for ds in datasets:
        other = transformed_dataset(ds)
        cases = [("simulated Mini", m, ds, None) for m in models]
        cases += [("other sensor", m, other, None) for m in models]
        cases += [("other sensor", f"{m} calibrated", other, weights[m]) for m in models]
        for sensor, label, data, w in cases:
            est = _estimator(ds.recipe, label.split()[0], w)
            errs = estimation_errors(data, est.estimate, ds.recipe.symmetry, progress)
            if by_case is not None:
                by_case.setdefault((sensor, label), []).extend(errs)
            row = error_stats(errs, ds.recipe.symmetry.round)
            row.update(connector=ds.recipe.name, sensor=sensor, model=label,
                       refused=row["failed"])  # fmt: skip
            table.rows.append({c: row.get(c) for c in ESTIMATION_COLUMNS})
            table.notes += _refusal_notes(f"{ds.recipe.name}, {sensor}, {label}", errs)
    table.notes.insert(0, "refused: the estimator gave no estimate (the domain gate's reason, "
                          "or another); counted as a 10 mm / 180° miss in the means")  # fmt: skip
    return table


def _refusal_notes(row: str, errors) -> list[str]:
    """The refusals' reasons of one row, the commonest first (numbers in them dropped)."""
    import re
    from collections import Counter

    why = Counter(re.sub(r"[-\d.]+", "#", e.failed)[:140] for e in errors if e.failed)
    return [f"{row}: {n} × {reason}" for reason, n in why.most_common(3)]
