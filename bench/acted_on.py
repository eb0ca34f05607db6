"""The accuracy of the estimates the cell acts on, from a per-pose CSV.

``cell bench estimation --per-pose`` writes every estimate as a row of
``estimation-poses.csv`` (:data:`bench.evaluation.POSE_COLUMNS`). Its tables count every
estimate at its error, a refused one included (a half turn the estimator declared
ambiguous counts as 180° off). A production engineer also asks how good the estimates are
that the cell inserts on as they stand: those without a doubt (``doubt`` empty: confident,
not ambiguous, the opening in view). This module summarises those rows; it adds no
measurement of its own.

Errors are mm and degrees modulo the part's symmetry, as in the CSV.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from bench.evaluation import Table, markdown

COLUMNS = [
    "method",
    "connector",
    "poses",
    "inserted as is",
    "trans mean",
    "trans p95",
    "trans worst",
    "rot mean",
    "rot p95",
    "rot worst",
]

NOTES = [
    "inserted as is: estimates with no doubt (confident, not ambiguous, the opening in "
    "view), which the cell inserts on without touching again; the others are touched again "
    "or refused, and the table above counts them at their error.",
    "trans mm, rot degrees modulo the part's symmetry, over those estimates only.",
]


class PoseCsvError(ValueError):
    """A per-pose CSV that cannot be summarised; the message names the file and row."""


def _float(row: dict[str, str], column: str, where: str) -> float | None:
    text = row.get(column)
    if text is None:
        raise PoseCsvError(f"{where}: no column {column!r}")
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise PoseCsvError(f"{where}: {column} = {text!r} is not a number") from None


def _stats(values: list[float], prefix: str) -> dict[str, float | None]:
    if not values:
        return {f"{prefix} mean": None, f"{prefix} p95": None, f"{prefix} worst": None}
    a = np.asarray(values)
    return {
        f"{prefix} mean": float(a.mean()),
        f"{prefix} p95": float(np.percentile(a, 95)),
        f"{prefix} worst": float(a.max()),
    }


def _without_rotation(path: Path) -> set[tuple[str, str]]:
    """The (method, connector) rows of the summary table beside a per-pose CSV
    (``estimation.csv``) that report no rotation: round parts, whose per-pose rotation
    error reads 0."""
    summary = path.with_name("estimation.csv")
    if not summary.exists():
        return set()
    with summary.open(newline="") as fh:
        return {(r["method"], r["connector"]) for r in csv.DictReader(fh) if not r.get("rot mean")}


def acted_on_table(path: Path) -> Table:
    """One row per (method, connector) of the per-pose CSV at ``path``: how many estimates
    the cell would insert on as they stand, and their errors (no rotation for the rows the
    summary beside it reports none for). Raises :class:`PoseCsvError` naming the file and
    row for a row it cannot read."""
    round_rows = _without_rotation(path)
    groups: dict[tuple[str, str], list[dict[str, str]]] = {}
    with path.open(newline="") as fh:
        for n, row in enumerate(csv.DictReader(fh), start=2):
            where = f"{path}:{n}"
            if "doubt" not in row or "method" not in row or "connector" not in row:
                raise PoseCsvError(f"{where}: not a per-pose CSV (needs method, connector, doubt)")
            row["_where"] = where
            groups.setdefault((row["method"], row["connector"]), []).append(row)
    table = Table("One touch: the estimates the cell inserts on as they stand", COLUMNS)
    for (method, connector), rows in groups.items():
        kept = [r for r in rows if r["doubt"] == "" and not r.get("failed")]
        trans = [_float(r, "trans mm", r["_where"]) for r in kept]
        rots = [_float(r, "rot deg", r["_where"]) for r in kept]
        if any(t is None for t in trans):
            raise PoseCsvError(f"{path}: a {connector} row without doubt has no trans mm")
        rot_values = [] if (method, connector) in round_rows else [r for r in rots if r is not None]
        row = {"method": method, "connector": connector, "poses": len(rows)}
        row["inserted as is"] = len(kept)
        row |= _stats(trans, "trans")  # every one a number: checked above
        row |= _stats(rot_values, "rot")
        table.rows.append(row)
    table.notes += NOTES
    return table


def acted_on_markdown(path: Path) -> str:
    """:func:`acted_on_table` of the per-pose CSV at ``path``, as Markdown."""
    return markdown(acted_on_table(path))
