"""A run's summary: the one flat record per cycle a fleet is queried by.

The runner writes it into the cycle's index line (``summary``), so a folder's index alone
answers fleet questions and is signed with the rest of the line; for a line written before
summaries existed, :func:`summary_of_log` reads the same record from the log file (the
timeline topics only, no images). Every field may be None where it is not known (no
estimate, no simulator truth, a log that is gone).

Fields (units in the names): ``cell``, ``seed``, ``cycle``, ``estimator``, ``software``,
``failure_kind``, ``failed_state``, ``x_mm``, ``y_mm``, ``theta_deg`` (the estimate,
``T_sp_sh``), ``confidence``, ``ambiguous``, ``error_trans_mm``, ``error_rot_deg`` (against
the simulator's truth), ``cycle_s`` (wall), ``estimate_s`` (wall), ``retouches``,
``peak_force_n`` (the largest axial force of the insertion, N).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: the summary's fields and their types, in order (the fleet table's columns after the index's)
FIELDS: dict[str, type] = {
    "cell": str,
    "seed": int,
    "cycle": int,
    "estimator": str,
    "software": str,
    "failure_kind": str,
    "failed_state": str,
    "x_mm": float,
    "y_mm": float,
    "theta_deg": float,
    "confidence": float,
    "ambiguous": bool,
    "error_trans_mm": float,
    "error_rot_deg": float,
    "cycle_s": float,
    "estimate_s": float,
    "retouches": int,
    "peak_force_n": float,
}


def _rounded(value: Any, digits: int = 5) -> float | None:
    return None if value is None else round(float(value), digits)


def summary_of_cycle(
    *,
    cell: str,
    seed: int,
    cycle: int,
    estimator: str,
    software: str,
    record: Any,
    error: dict[str, float] | None,
    cycle_s: float,
) -> dict[str, Any]:
    """The summary of a cycle that just ran, from its :class:`cell.sequence.CycleRecord`."""
    est, insertion = record.estimate, record.insertion
    pose = None if est is None else est.T_sp_sh
    return {
        "cell": cell,
        "seed": seed,
        "cycle": cycle,
        "estimator": estimator,
        "software": software,
        "failure_kind": str(record.failure_kind or ""),
        "failed_state": record.failed_state or "",
        "x_mm": None if pose is None else _rounded(pose.x_mm),
        "y_mm": None if pose is None else _rounded(pose.y_mm),
        "theta_deg": None if pose is None else _rounded(pose.theta_deg, 4),
        "confidence": None if est is None else _rounded(est.confidence, 4),
        "ambiguous": None if est is None else bool(est.ambiguous),
        "error_trans_mm": None if error is None else _rounded(error["trans_mm"]),
        "error_rot_deg": None if error is None else _rounded(error["rot_deg"], 4),
        "cycle_s": _rounded(cycle_s, 4),
        "estimate_s": _rounded(record.estimate_wall_s, 4) if est is not None else None,
        "retouches": int(record.retouches),
        "peak_force_n": None if insertion is None else _rounded(insertion.max_force_n, 3),
    }


def summary_of_log(path: Path) -> dict[str, Any]:
    """The summary of a logged cycle, read from its log (raises
    :class:`cell.errors.LogError` if it cannot be read)."""
    from cell.logs.audit import audit_log
    from cell.logs.read import read_log

    a = audit_log(path)
    run = read_log(path, topics=[], with_attachments=False).run()
    est = a.estimate or {}
    pose = est.get("T_sp_sh") or {}
    err = a.estimate_error or {}
    span = [s.duration_s for s in a.states if s.duration_s is not None]
    return {
        "cell": run.get("cell"),
        "seed": a.seed,
        "cycle": _int(run.get("cycle")),
        "estimator": _plugin(run.get("plugin.estimator")),
        "software": a.software,
        "failure_kind": a.failure_kind,
        "failed_state": a.final_state if a.outcome != "success" else "",
        "x_mm": _rounded(pose.get("x_mm")),
        "y_mm": _rounded(pose.get("y_mm")),
        "theta_deg": _rounded(pose.get("theta_deg"), 4),
        "confidence": _rounded(est.get("confidence"), 4),
        "ambiguous": est.get("ambiguous"),
        "error_trans_mm": _rounded(err.get("trans_mm")),
        "error_rot_deg": _rounded(err.get("rot_deg"), 4),
        "cycle_s": _rounded(sum(span), 4) if span else None,  # on the log's clock
        "estimate_s": None,
        "retouches": a.retouches,
        "peak_force_n": None if a.max_force_n is None else _rounded(abs(a.max_force_n), 3),
    }


def _int(text: object) -> int | None:
    try:
        return int(str(text))
    except ValueError:
        return None


def _plugin(label: object) -> str | None:
    """The plugin's name from a log's ``plugin.<role>`` label (``name (package x.y)``)."""
    return None if label is None else str(label).split(" ", 1)[0]
