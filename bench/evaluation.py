"""The paper's three tables as benchmarks: reconstruction (III), estimation (I), insertion (II).

Each returns a :class:`Table` (rows of named cells, the paper's numbers beside ours) that
:func:`write_outputs` turns into Markdown and CSV files; the CLI prints it and ``--json``
dumps it. Datasets come from :mod:`bench.datasets` (seeded, cached). Nothing here is tuned
on these poses: the estimator's parameters come from the recipes, fixed beforehand.
"""

from __future__ import annotations

import contextlib
import csv
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.datasets import TouchDataset, touch_dataset
from bench.estimation_tasks import CHUNKS_PER_CPU, chunks
from cell.contracts import Estimate, PluginContext
from cell.errors import CellError
from cell.executor import Executor, worker_cached
from cell.failures import count_causes, first_of_each
from cell.geometry import SE2, pose_error
from plugins.estimator.gradient_models import load_model
from plugins.estimator.photometric import match_illumination
from plugins.sensor.taxim_sensor import MM_PER_PIXEL

#: Paper Table III (MLP, CNN): MAE Gx, Gy (mm/pixel), θx, θy (degrees).
PAPER_RECONSTRUCTION = {
    ("audio_jack", "peg"): ((0.003, 0.004, 0.146, 0.203), (0.002, 0.001, 0.077, 0.069)),
    ("audio_jack", "hole"): ((0.008, 0.010, 0.436, 0.547), (0.007, 0.006, 0.362, 0.326)),
    ("lightning", "peg"): ((0.005, 0.007, 0.274, 0.369), (0.004, 0.003, 0.196, 0.177)),
    ("lightning", "hole"): ((0.009, 0.011, 0.487, 0.601), (0.008, 0.007, 0.450, 0.407)),
    ("usb_c", "peg"): ((0.008, 0.010, 0.457, 0.560), (0.007, 0.007, 0.400, 0.374)),
    ("usb_c", "hole"): ((0.009, 0.011, 0.524, 0.609), (0.010, 0.009, 0.572, 0.521)),
}
#: Paper Table I: mean (std) translation mm, rotation degrees (None: round part).
PAPER_ESTIMATION = {
    ("feature-match", "audio_jack"): ((0.78, 0.39), None),
    ("feature-match", "lightning"): ((2.25, 1.74), (31.64, 33.45)),
    ("feature-match", "usb_c"): ((2.42, 2.13), (28.29, 28.4)),
    ("w/o-preprocess", "audio_jack"): ((3.6, 1.21), None),
    ("w/o-preprocess", "lightning"): ((3.68, 1.05), (44.56, 30.73)),
    ("w/o-preprocess", "usb_c"): ((3.5, 1.20), (45.47, 30.82)),
    ("touch2insert", "audio_jack"): ((0.56, 0.23), None),
    ("touch2insert", "lightning"): ((0.78, 0.30), (4.36, 4.44)),
    ("touch2insert", "usb_c"): ((0.60, 0.26), (2.43, 2.14)),
}
#: Paper Table II: real-robot insertion successes out of 20.
PAPER_INSERTION = {"audio_jack": (19, 20), "lightning": (20, 20), "usb_c": (13, 20)}


@dataclass
class Table:
    """A benchmark table: ``columns`` name the cells of every row (a dict)."""

    title: str
    columns: list[str]
    rows: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {
            "title": self.title,
            "columns": self.columns,
            "rows": self.rows,
            "notes": self.notes,
        }


def fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        if value == 0:
            return "0"
        if abs(value) < 0.01:
            return f"{value:.4f}"
        return f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def markdown(table: Table) -> str:
    lines = [f"### {table.title}", "", "| " + " | ".join(table.columns) + " |"]
    lines.append("|" + "---|" * len(table.columns))
    for row in table.rows:
        lines.append("| " + " | ".join(fmt(row.get(c)) for c in table.columns) + " |")
    lines += [""] + [f"- {n}" for n in table.notes]
    return "\n".join(lines) + "\n"


def write_outputs(table: Table, folder: Path, stem: str) -> list[Path]:
    """``stem.md`` and ``stem.csv`` in ``folder``; returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    md, cs = folder / f"{stem}.md", folder / f"{stem}.csv"
    md.write_text(markdown(table))
    with cs.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=table.columns)
        w.writeheader()
        for row in table.rows:
            w.writerow({c: row.get(c) for c in table.columns})
    return [md, cs]


# ------------------------------------------------------------------ Table III: reconstruction


def gradient_mae(pred_gx, pred_gy, true_gx, true_gy) -> tuple[float, float, float, float]:
    """MAE over all H×W pixels of G (mm/pixel) and θ = arctan(G) (degrees), as the paper.

    Inputs are px/px (= mm/mm); G in mm/pixel is that times the pixel size.
    """
    g = [a * MM_PER_PIXEL for a in (pred_gx, pred_gy, true_gx, true_gy)]
    th = [np.degrees(np.arctan(a)) for a in g]
    return (
        float(np.mean(np.abs(g[0] - g[2]))),
        float(np.mean(np.abs(g[1] - g[3]))),
        float(np.mean(np.abs(th[0] - th[2]))),
        float(np.mean(np.abs(th[1] - th[3]))),
    )


def reconstruction_table(
    datasets: list[TouchDataset],
    models: list[str],
    progress: Callable[[], None] | None = None,
    executor: Executor | None = None,
) -> Table:
    """MAE of each gradient model on the peg and every hole frame of each dataset (with a
    Ray ``executor``, chunks of frames as tasks: the same table)."""
    loaded = {m: load_model(m) for m in models}  # a missing model fails here, before any task
    local = executor is None or executor.name == "local"
    jobs = _reconstruction_jobs(datasets, 1 if local else executor.cpus * CHUNKS_PER_CPU)
    shared = (datasets, tuple(models))
    if local:
        found = [_reconstruction_errors(shared, job, progress, loaded) for job in jobs]
    else:
        tick = (lambda i: [progress() for _ in jobs[i][2]]) if progress else None
        found = executor.map(_reconstruction_errors, shared, jobs, tick)
    errors: dict[tuple[int, str], dict[str, list]] = {}
    for (d, part, _), errs in zip(jobs, found, strict=True):
        for m, e in errs.items():
            errors.setdefault((d, part), {}).setdefault(m, []).extend(e)
    cols = ["connector", "part", "model", "frames", "Gx", "Gy", "θx", "θy"]
    cols += ["paper MLP Gx", "paper MLP θx", "paper CNN Gx", "paper CNN θx"]
    table = Table("Reconstruction (paper Table III): MAE over all pixels", cols)
    for (d, part), errs in errors.items():
        name = datasets[d].recipe.name
        for m in models:
            table.rows.append(_reconstruction_row(name, part, m, errs[m]))
    table.notes.append(
        "G in mm/pixel and θ = arctan(G) in degrees over all H×W pixels, as the paper defines "
        "them; ground truth is the deformed gel Taxim rendered. Paper numbers: real sensor.",
    )
    table.notes.append(
        "Frames are brought to their background's brightness first, as the estimator reads "
        "them (plugins/estimator/photometric.py).",
    )
    return table


def _reconstruction_jobs(datasets, count: int) -> list[tuple[int, str, list[int]]]:
    """(dataset, part, frame indices): the peg frame alone, the hole frames in ``count``
    chunks (a frame's noise depends only on its index, so chunks change no number)."""
    jobs = []
    for d, ds in enumerate(datasets):
        jobs.append((d, "peg", [0]))
        jobs += [(d, "hole", piece) for piece in chunks(len(ds.poses), count)]
    return jobs


def _reconstruction_errors(shared, job, progress=None, loaded: dict | None = None) -> dict:
    """Each model's :func:`gradient_mae` on the job's frames, in frame order; ``loaded``:
    the models (on a worker, loaded once per process)."""
    datasets, models = shared
    d, part, indices = job
    ds = datasets[d]
    bg = ds.background().image
    if loaded is None:
        loaded = {m: worker_cached(("gradient model", m), lambda m=m: load_model(m))
                  for m in models}  # fmt: skip
    errs: dict[str, list] = {m: [] for m in models}
    for i in indices:
        frame = ds.frames(i)[0 if part == "peg" else 1]
        image = match_illumination(frame.image, bg)  # as the estimator reads it
        for m, model in loaded.items():
            gx, gy = model.predict(image, bg)
            errs[m].append(gradient_mae(gx, gy, frame.truth.grad_x, frame.truth.grad_y))
        if progress:
            progress()
    return errs


def _reconstruction_row(connector: str, part: str, model: str, errs: list) -> dict[str, Any]:
    """One row of Table III: the mean MAE of ``model`` over the frames, the paper's beside."""
    e = np.mean(errs, axis=0)
    row = dict(zip(["Gx", "Gy", "θx", "θy"], map(float, e), strict=True))
    row.update(connector=connector, part=part, model=model, frames=len(errs))
    paper = PAPER_RECONSTRUCTION.get((connector, part))
    if paper:
        row.update({"paper MLP Gx": paper[0][0], "paper MLP θx": paper[0][2],
                    "paper CNN Gx": paper[1][0], "paper CNN θx": paper[1][2]})  # fmt: skip
    return row


# ------------------------------------------------------------------ Table I: estimation


@dataclass
class PoseError:
    trans_mm: float
    rot_deg: float
    seconds: float
    failed: str = ""
    estimate: SE2 | None = None
    #: whether the cell would insert on this estimate as it stands (no re-touch first); None
    #: for a method that reports no confidence (the baselines)
    trusted: bool | None = None
    #: the estimate's confidence (None for a method that reports none)
    confidence: float | None = None
    #: why the cell would touch again before inserting ("" when it would insert as it stands;
    #: :func:`cell.touch_policy.retouch_reason`)
    doubt: str = ""
    #: whether the cell may insert on it once its re-touches are spent: confident and not
    #: ambiguous (an opening cut by the view may only if no view holds it whole); None as
    #: ``trusted``
    insertable: bool | None = None

    def confidently_wrong(self) -> bool:
        """Confident and not ambiguous, yet off by more than 0.5 mm or 5° (modulo the part's
        symmetry): issue 15's definition, as ``insertable`` says it (an opening cut by the
        view counts where the cell may insert on it once its re-touches are spent: one no view
        holds whole, :func:`cell.touch_policy.opening_fits_view`)."""
        off = self.trans_mm > 0.5 or self.rot_deg > 5
        return bool(self.insertable) and not self.failed and off


def t2i_estimator(recipe, model: str, precision: str = "float32"):
    """The touch2insert estimator with gradient model ``model``, its arithmetic
    ``precision`` (the estimator's param) and otherwise default params."""
    from plugins.estimator.touch2insert import Touch2InsertEstimator

    params = {"gradient_model": model, "precision": precision}
    return Touch2InsertEstimator(params, PluginContext(recipe, 0, None))


def t2i_method(model: str, precision: str = "float32") -> str:
    """The benchmark's name for touch2insert with ``model``: ``touch2insert[cnn]``, and
    ``touch2insert[cnn,bfloat16]`` when it runs in another precision than float32."""
    return (
        f"touch2insert[{model}]" if precision == "float32" else f"touch2insert[{model},{precision}]"
    )


def estimation_methods(
    recipe, models: list[str], precision: str = "float32"
) -> dict[str, Callable]:
    """Method name → f(peg, hole, background) → T_sp_sh. GT uses the rendered gel heights.
    ``precision`` is the touch2insert estimators' arithmetic (see :func:`t2i_method`)."""
    from plugins.estimator import baselines

    methods: dict[str, Callable] = {}
    estimators = {m: t2i_estimator(recipe, m, precision) for m in models}
    for m, est in estimators.items():
        methods[t2i_method(m, precision)] = est.estimate
    gt = estimators[models[0]]  # its filtering and registration; its model only for baselines

    def ground_truth(p, h, b):
        clouds = gt.clouds_from_heights(p.truth.gel_height_mm, h.truth.gel_height_mm, p, h)
        t0 = time.perf_counter()
        return gt.register(
            *clouds,
            t0,
            "gt-height",
            hole_mm_per_pixel=h.mm_per_pixel,
            peg_mm_per_pixel=p.mm_per_pixel,
        )

    methods["gt-height"] = ground_truth
    recon = gt.reconstructor

    def heights(p, h, b):
        return (
            recon.height_mm(p.image, b.image, p.mm_per_pixel),
            recon.height_mm(h.image, b.image, h.mm_per_pixel),
        )

    methods["w/o-preprocess"] = lambda p, h, b: baselines.without_preprocess(
        *heights(p, h, b), p.mm_per_pixel
    )
    methods["feature-match"] = lambda p, h, b: baselines.feature_match(
        *heights(p, h, b), p.mm_per_pixel
    )
    return methods


def estimation_errors(
    ds: TouchDataset,
    method: Callable,
    symmetry,
    progress: Callable[[], None] | None = None,
    indices: Sequence[int] | None = None,
) -> list[PoseError]:
    """The errors of ``method`` on the dataset's poses (or on ``indices`` of them)."""
    from cell.touch_policy import half_view_mm, retouch_reason

    bg = ds.background()
    out = []
    for i in range(len(ds.poses)) if indices is None else indices:
        truth = ds.poses[i]
        peg, hole = ds.frames(i)
        est, seconds, failed = timed_estimate(method, peg, hole, bg)
        if failed:
            out.append(PoseError(math.nan, math.nan, seconds, failed))
            continue
        trusted = confidence = insertable = None
        doubt = ""
        if isinstance(est, Estimate):  # a method with a confidence: would the cell insert?
            doubt, insertable = retouch_reason(est, ds.recipe.process, half_view_mm(hole))
            trusted, confidence = doubt == "", est.confidence
            est = est.T_sp_sh
        et, er = pose_error(est, truth, symmetry)
        out.append(PoseError(et, er, seconds, "", est, trusted, confidence, doubt, insertable))
        if progress:
            progress()
    return out


def timed_estimate(estimate: Callable[..., Any], *frames: Any) -> tuple[Any, float, str]:
    """Call ``estimate(*frames)``: its result (None if it failed), the seconds it took, and
    why it failed ("" if it did not). A failed estimate is a data point, not an error."""
    t0 = time.perf_counter()
    try:
        result = estimate(*frames)
    except (CellError, ValueError) as exc:
        return None, time.perf_counter() - t0, str(exc)
    return result, time.perf_counter() - t0, ""


@dataclass
class _Touching:
    """One pose's touches so far in :func:`retouched_errors`: the hole in the current touch's
    sensor frame, that frame in the first touch's, the policy's state and the seconds spent."""

    truth: SE2
    sensor: SE2 = field(default_factory=SE2)
    state: Any = None  # cell.touch_policy.TouchState
    seconds: float = 0.0


def retouched_errors(
    ds: TouchDataset, estimator, progress: Callable[[], None] | None = None
) -> tuple[list[PoseError], int]:
    """touch2insert as the cell runs it: after every estimate the cell's own policy
    (:func:`cell.touch_policy.next_step`) says insert, touch again (a doubtful or cut estimate,
    centred and turned as the cell would, up to the recipe's ``retouch_retries``; the reversal
    touches of a keyed round part, whose two estimates are fused) or refuse. The estimate
    inserted on counts; a refused one is a failure.

    Each further touch is rendered by Taxim at the hole's pose in the moved sensor frame
    (cached like the grid; sensor noise seed + round); the peg touch stays the same. Returns
    the per-pose errors (seconds: all of that pose's estimates) and how many poses were
    re-touched (the reversal touch is not a re-touch).
    """
    from cell.touch_policy import (
        TouchState,
        half_view_mm,
        max_hole_touches,
        next_step,
        search_pose,
    )

    process, symmetry = ds.recipe.process, ds.recipe.symmetry
    bg = ds.background()
    out: dict[int, PoseError] = {}
    states: dict[int, TouchState] = {}
    pending = {i: _Touching(truth, state=TouchState()) for i, truth in enumerate(ds.poses)}
    holes: TouchDataset = ds
    for touch in range(max_hole_touches(process)):
        moved: dict[int, _Touching] = {}
        for j, (i, t) in enumerate(pending.items()):
            peg, _ = ds.frames(i)
            _, hole = holes.frames(i if touch == 0 else j)
            est, seconds, failed = timed_estimate(estimator.estimate, peg, hole, bg)
            t.seconds += seconds
            if failed:
                out[i] = PoseError(math.nan, math.nan, t.seconds, failed)
                continue
            step = next_step(est, t.sensor, ds.recipe, half_view_mm(hole), t.state)
            states[i] = step.state
            if step.action == "insert":
                et, er = pose_error(step.estimate.T_sp_sh, t.truth, symmetry)
                out[i] = PoseError(
                    et, er, t.seconds, "", step.estimate.T_sp_sh, True,
                    step.estimate.confidence, "", True,
                )  # fmt: skip
            elif step.action == "refuse":
                out[i] = PoseError(math.nan, math.nan, t.seconds, step.note)
            else:
                at = step.touch_at
                if at is None:  # nothing seen: the search pattern about the first touch
                    at = t.sensor.inverse() @ search_pose(step.state.retouches, process)
                moved[i] = _Touching(at.inverse() @ t.truth, t.sensor @ at, step.state, t.seconds)
            if progress and touch == 0:
                progress()
        if not moved:
            break
        if touch + 1 == max_hole_touches(process):  # the policy broke its own bound: a bug
            raise RuntimeError(f"poses {sorted(moved)} asked for more hole touches than allowed")
        holes = touch_dataset(ds.recipe, [t.truth for t in moved.values()], ds.seed + touch + 1)
        holes.noise_params = ds.noise_params
        pending = moved
    retouched = sum(1 for s in states.values() if s.retouches > 0)
    return [out[i] for i in sorted(out)], retouched


def error_stats(errors: list[PoseError], round_part: bool) -> dict[str, Any]:
    """Mean, std, p95, worst; a failed pose counts as a miss of 10 mm / 180° (stated)."""
    t = np.array([10.0 if e.failed else e.trans_mm for e in errors])
    a = np.array([180.0 if e.failed else e.rot_deg for e in errors])
    s = np.array([e.seconds for e in errors])
    judged = [e for e in errors if e.trusted is not None]
    row = {
        "poses": len(errors),
        "failed": sum(bool(e.failed) for e in errors),
        "doubtful": sum(not e.trusted for e in judged if not e.failed) if judged else "—",
        "conf. wrong": sum(e.confidently_wrong() for e in errors) if judged else "—",
        "trans mean": float(t.mean()),
        "trans std": float(t.std()),
        "trans p95": float(np.percentile(t, 95)),
        "trans worst": float(t.max()),
        "time median": float(np.median(s)),
        "time p95": float(np.percentile(s, 95)),
    }
    if not round_part:
        row.update(
            {
                "rot mean": float(a.mean()),
                "rot std": float(a.std()),
                "rot p95": float(np.percentile(a, 95)),
                "rot worst": float(a.max()),
            }
        )
    return row


ESTIMATION_COLUMNS = [
    "method",
    "connector",
    "poses",
    "failed",
    "doubtful",
    "conf. wrong",
    "re-touched",
    "trans mean",
    "trans std",
    "trans p95",
    "trans worst",
    "rot mean",
    "rot std",
    "rot p95",
    "rot worst",
    "time median",
    "time p95",
    "paper trans",
    "paper rot",
]


def paper_cells(method: str, connector: str) -> dict[str, str]:
    key = "touch2insert" if method.startswith("touch2insert") else method
    paper = PAPER_ESTIMATION.get((key, connector))
    if paper is None:
        return {}
    (tm, ts), rot = paper
    return {
        "paper trans": f"{tm} ({ts})",
        "paper rot": "—" if rot is None else f"{rot[0]} ({rot[1]})",
    }


def estimation_row(
    method: str, recipe, errors: list[PoseError], extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One Table I row: the error statistics, and ``extra`` cells or else the paper's cells
    (the paper's numbers stand beside single-touch methods only)."""
    row: dict[str, Any] = {"method": method, "connector": recipe.name}
    row.update(error_stats(errors, recipe.symmetry.round))
    row.update(extra if extra is not None else paper_cells(method, recipe.name))
    return row


#: the shipped model every error histogram draws, whatever else was benchmarked
ESTIMATION_NOTES = [
    "trans mm, rot degrees (symmetry as the paper: round parts ignore rotation, USB-C and "
    "Lightning modulo 180°), time s per estimate (both reconstructions + registration).",
    "A failed estimate counts as a 10 mm / 180° miss.",
    "gt-height: the rendered gel heights through the same filtering and registration.",
    "touch2insert[…]+retouch: as the cell runs: a doubtful estimate, or one whose hole "
    "cross-section reaches the edge of the view, is touched again (rendered; centred on the "
    "estimated hole, or on what was seen of it when in doubt; sensor noise seed + round), up "
    "to the recipe's retouch_retries; still doubtful then counts as failed (the cell aborts). "
    "re-touched counts the poses touched again; time is all of a pose's estimates.",
    "feature-match stands in for EDTER + OmniGlue (OpenCV Canny + ORB + RANSAC).",
]


def _no_progress(label: str, total: int):
    return contextlib.nullcontext(lambda: None)


def estimation_table(
    datasets: list[TouchDataset],
    methods: list[str],
    models: list[str],
    precision: str,
    title: str,
    progress: Callable[[str, int], Any] = _no_progress,
    executor=None,
) -> tuple[Table, dict[tuple[str, str], list[PoseError]]]:
    """Paper Table I over ``datasets``: one row per (method, connector), touch2insert once per
    gradient model, ``touch2insert+retouch`` as the cell runs it; also every row's errors by
    (method, connector). ``progress(label, total)`` is a context manager per dataset that
    yields a callable advancing it by one estimate. With an ``executor`` other than local
    (:mod:`cell.executor`), the estimates run as its tasks (:mod:`bench.estimation_tasks`);
    the rows are the same."""
    from bench.estimation_tasks import retouch_errors, single_touch_errors

    table = Table(title, ESTIMATION_COLUMNS)
    results: dict[tuple[str, str], list[PoseError]] = {}
    for ds in datasets:
        available = estimation_methods(ds.recipe, models, precision)
        chosen = {k: f for k, f in available.items() if k.split("[")[0] in methods or k in methods}
        retouch = models if "touch2insert+retouch" in methods else []
        with progress(ds.recipe.name, (len(chosen) + len(retouch)) * len(ds.poses)) as advance:
            for name, fn in chosen.items():
                errs = single_touch_errors(executor, ds, name, fn, (models, precision), advance)
                results[(name, ds.recipe.name)] = errs
                table.rows.append(estimation_row(name, ds.recipe, errs))
            for m in retouch:
                errs, n = retouch_errors(executor, ds, m, precision, advance)
                name = f"{t2i_method(m, precision)}+retouch"
                results[(name, ds.recipe.name)] = errs
                table.rows.append(estimation_row(name, ds.recipe, errs, {"re-touched": n}))
    table.notes += ESTIMATION_NOTES + failure_notes(results)
    return table, results


#: the columns of the per-pose CSV (:func:`write_pose_errors`)
POSE_COLUMNS = [
    "method",
    "connector",
    "pose",
    "true x mm",
    "true y mm",
    "true theta deg",
    "trans mm",
    "rot deg",
    "confidence",
    "doubt",
    "insertable",
    "failed",
    "seconds",
]


def write_pose_errors(
    path: Path, datasets: list[TouchDataset], results: dict[tuple[str, str], list[PoseError]]
) -> Path:
    """Every estimate of the table as one CSV row (:data:`POSE_COLUMNS`): the pose it was
    made at (the first touch's truth: hole in sensor frame, mm and degrees), its errors
    (mm, degrees modulo the part's symmetry; empty when it failed), its confidence, why the
    cell would touch again ("" if it would insert) and whether it may insert on it. For a
    ``+retouch`` row the errors are those of the estimate inserted on."""
    poses = {ds.recipe.name: ds.poses for ds in datasets}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(POSE_COLUMNS)
        for (method, connector), errors in results.items():
            for i, (truth, e) in enumerate(zip(poses[connector], errors, strict=True)):
                w.writerow([
                    method, connector, i,
                    f"{truth.x_mm:.4f}", f"{truth.y_mm:.4f}", f"{truth.theta_deg % 360:.3f}",
                    "" if e.failed else f"{e.trans_mm:.4f}",
                    "" if e.failed or math.isnan(e.rot_deg) else f"{e.rot_deg:.3f}",
                    "" if e.confidence is None else f"{e.confidence:.3f}",
                    e.doubt, "" if e.insertable is None else e.insertable, e.failed,
                    f"{e.seconds:.3f}",
                ])  # fmt: skip
    return path


def failure_notes(results: dict[tuple[str, str], list[PoseError]]) -> list[str]:
    """Why estimates failed, per (method, connector): each category of cause (the cell's
    grouping rule, :func:`cell.failures.cause_category`) counted, with its first in full."""
    notes = []
    for (method, connector), errors in results.items():
        causes = [f"estimate: {e.failed}" for e in errors if e.failed]
        first = first_of_each(causes)
        for category, n in count_causes(causes).items():
            notes.append(f"failed, {connector} {method}: {n} × {first[category]}")
    return notes


REFERENCE_MODEL = "cnn"


def add_reference_errors(
    datasets: list[TouchDataset],
    results: dict[tuple[str, str], list[PoseError]],
    progress: Callable[[], None] | None = None,
) -> list[str]:
    """Add the shipped CNN's errors (float32) to ``results`` for every dataset that lacks
    them, so each histogram shows the reference; returns the connectors it had to run."""
    name = t2i_method(REFERENCE_MODEL)
    ran = []
    for ds in datasets:
        if (name, ds.recipe.name) in results:
            continue
        est = t2i_estimator(ds.recipe, REFERENCE_MODEL)
        results[(name, ds.recipe.name)] = estimation_errors(
            ds, est.estimate, ds.recipe.symmetry, progress
        )
        ran.append(ds.recipe.name)
    return ran


def estimation_figures(
    folder: Path,
    datasets: list[TouchDataset],
    results: dict[tuple[str, str], list[PoseError]],
    model: str,
    precision: str = "float32",
) -> list[Path]:
    """Error histograms per connector, and touch2insert's (``model`` in ``precision``) best
    and worst registration overlays (peg red, moved by the estimate; hole blue), like the
    paper's Fig. 5 and 6."""
    import matplotlib

    matplotlib.use("Agg")

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for ds in datasets:
        paths.append(_error_histogram(folder, ds, results))
        errs = results.get((t2i_method(model, precision), name := ds.recipe.name))
        if errs and any(not e.failed for e in errs):
            est = t2i_estimator(ds.recipe, model, precision)
            paths.append(_best_and_worst_overlay(folder / f"overlay_{name}.png", ds, errs, est))
    return paths


def _error_histogram(
    folder: Path, ds: TouchDataset, results: dict[tuple[str, str], list[PoseError]]
) -> Path:
    """One connector's translation errors (mm, log scale) per method, the clearance marked."""
    import matplotlib.pyplot as plt

    from cell.plotlegend import legend_below

    name = ds.recipe.name
    fig, ax = plt.subplots(figsize=(6, 3.2))
    bins = np.logspace(-3, 1.2, 40)
    for (method, conn), errs in results.items():
        if conn == name:
            t = [10.0 if e.failed else max(e.trans_mm, 1e-3) for e in errs]
            ax.hist(t, bins=bins, histtype="step", label=method)
    ax.axvline(ds.recipe.clearance_mm(), color="k", ls="--", lw=0.8,
               label=f"clearance {ds.recipe.clearance_mm():.3f} mm")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("translation error (mm)")
    ax.set_ylabel("poses")
    ax.set_title(f"{name}: {len(ds.poses)} poses")
    legend_below(ax)
    fig.tight_layout()
    path = folder / f"hist_{name}.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _best_and_worst_overlay(path: Path, ds: TouchDataset, errs: list[PoseError], est) -> Path:
    """The estimator's best and worst registered poses side by side (sensor frame, mm)."""
    import matplotlib.pyplot as plt

    from cell.plotlegend import figure_legend_below

    ok = [i for i, e in enumerate(errs) if not e.failed]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    bg = ds.background()
    picks = (
        ("best", min(ok, key=lambda i: errs[i].trans_mm)),
        ("worst", max(ok, key=lambda i: errs[i].trans_mm)),
    )
    for ax, (label, i) in zip(axes, picks, strict=True):
        peg, hole = ds.frames(i)
        e = est.estimate(peg, hole, bg)
        moved = e.placed_peg_points_mm()
        ax.scatter(*e.hole_points_mm.T, s=1, c="tab:blue", label="hole")
        ax.scatter(*moved.T, s=1, c="tab:red", label="peg (estimate)")
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_title(
            f"{label}: pose {i}, {errs[i].trans_mm:.3f} mm, {errs[i].rot_deg:.2f}°", fontsize=9
        )
    figure_legend_below(fig, axes[0], ncol=2, markerscale=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


# ------------------------------------------------------------------ Table II: insertion


def insertion_table(
    recipe_paths: list[Path],
    cell_path: Path,
    estimators: list[str],
    cycles: int,
    seed: int,
    log_dir: Path,
    progress: Callable[[], None] | None = None,
    executor=None,
) -> Table:
    """Success rate and failure causes over ``cycles`` seeded cycles per connector; with an
    ``executor`` other than local, the cycles run as its tasks (:mod:`bench.insertion_tasks`)."""
    from bench.insertion_tasks import insertion_results
    from cell.failures import cause_category
    from cell.recipe import load_recipe

    cols = ["connector", "estimator", "cycles", "success", "rate %", "aborted", "jammed"]
    cols += ["other", "failure causes", "median estimate s", "paper (real robot)"]
    table = Table("Insertion (paper Table II): simulated cell, real-robot protocol", cols)
    for path in recipe_paths:
        for name in estimators:
            results = insertion_results(executor, (path, cell_path, seed, name, log_dir), cycles,
                                        progress)  # fmt: skip
            causes: dict[str, int] = {}
            for r in results:
                if r.outcome != "success":
                    causes[cause_category(r.cause)] = causes.get(cause_category(r.cause), 0) + 1
            ok = sum(r.outcome == "success" for r in results)
            failed = [r for r in results if r.outcome != "success"]
            # refused before inserting (the estimate could not be trusted): the cell aborted
            aborted = sum(r.failed_state == "estimate" for r in failed)
            jammed = sum(r.failed_state == "stiffness_insert" for r in failed)
            est_t = [r.estimate_s for r in results if r.estimate_s is not None]
            recipe_name = load_recipe(path).name
            paper = PAPER_INSERTION.get(recipe_name)
            label = f"{name} (ORACLE)" if results and results[0].oracle else name
            table.rows.append(
                {
                    "connector": recipe_name,
                    "estimator": label,
                    "cycles": cycles,
                    "success": ok,
                    "rate %": 100.0 * ok / cycles,
                    "aborted": aborted,
                    "jammed": jammed,
                    "other": len(failed) - aborted - jammed,
                    "failure causes": "; ".join(f"{n} × {c}" for c, n in causes.items()) or "—",
                    "median estimate s": float(np.median(est_t)) if est_t else None,
                    "paper (real robot)": f"{paper[0]}/{paper[1]}" if paper else "—",
                }
            )
    table.notes.append(
        "Hole perturbed per cycle: Δx, Δy ~ U(−4, 4) mm, Δθ ~ U(0, 360)° (the paper's "
        "real-robot protocol), seeded by (seed, cycle). Outcomes from the contact model.",
    )
    table.notes.append(
        "aborted: the cell refused to insert (an estimate it could not trust after its "
        "re-touches); jammed: the insertion stalled (the contact model's cause); other: any "
        "other state."
    )
    return table


# ------------------------------------------------------------------ reliability

#: confidence bins of the reliability table (the last is closed)
CONFIDENCE_BINS = (0.0, 0.6, 0.7, 0.8, 0.9, 1.0)
RELIABILITY_COLUMNS = ["frames", "model", "confidence", "estimates", "trans mean", "trans p95",
                       "share > 0.5 mm or 5°"]  # fmt: skip


def reliability_table(by_case: dict) -> Table:
    """Error against confidence, per (frames, model) of ``by_case`` (→ pose errors): does a
    higher confidence mean a smaller error? Refused estimates have no confidence and are
    left out; doubtful ones (that the cell would touch again) are in."""
    table = Table("Reliability: error against the estimate's confidence", RELIABILITY_COLUMNS)
    for (frames, model), errs in by_case.items():
        scored = [e for e in errs if not e.failed and e.confidence is not None]
        for low, high in zip(CONFIDENCE_BINS, CONFIDENCE_BINS[1:], strict=False):
            last = high == CONFIDENCE_BINS[-1]
            inside = [e for e in scored
                      if low <= e.confidence < high or (last and e.confidence == high)]  # fmt: skip
            if not inside:
                continue
            trans = np.array([e.trans_mm for e in inside])
            wrong = sum(e.trans_mm > 0.5 or e.rot_deg > 5 for e in inside)
            table.rows.append({
                "frames": frames, "model": model, "confidence": f"{low:.1f}–{high:.1f}",
                "estimates": len(inside), "trans mean": float(trans.mean()),
                "trans p95": float(np.percentile(trans, 95)),
                "share > 0.5 mm or 5°": wrong / len(inside),
            })  # fmt: skip
    table.notes.append("below 0.6 the cell does not insert (the recipes' min_confidence); "
                       "rotation errors modulo each part's symmetry")  # fmt: skip
    return table
