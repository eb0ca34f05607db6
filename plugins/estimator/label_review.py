"""The presses the automatic labeller was unsure of, for a person to check without a GUI
toolkit: a contact sheet (each press with the circle found, or none) and a labels file to
edit; the edited file is then written as the SDK's ``label.npz``, one per press.

``labels-to-check.csv``: ``reldir,x_px,y_px,radius_px,quality,reason,use``. Edit x, y and
radius (image pixels: x = column, y = row) where the circle is wrong, and set ``use`` to
``yes`` for a press to label or ``no`` to leave it out.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np

from plugins.estimator.calibration_folder import (
    LABEL,
    CalibrationDataError,
    CircleLabel,
    write_label,
)

REVIEW_CSV = "labels-to-check.csv"
REVIEW_SHEET = "labels-to-check.png"
COLUMNS = ("reldir", "x_px", "y_px", "radius_px", "quality", "reason", "use")
#: contact sheet: presses per row
SHEET_COLUMNS = 4


def write_review(root: Path, unsure) -> tuple[Path, Path]:
    """The labels file and the contact sheet for the ``unsure`` presses
    (:class:`plugins.estimator.folder_calibration.UnsurePress`), in ``root``."""
    csv_path, sheet_path = root / REVIEW_CSV, root / REVIEW_SHEET
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for u in unsure:
            c = u.label
            cells = ["", "", ""] if c is None else [f"{c.x_px:.1f}", f"{c.y_px:.1f}",
                                                     f"{c.radius_px:.1f}"]  # fmt: skip
            writer.writerow([u.press.reldir, *cells, f"{u.quality:.2f}", u.reason, "yes"])
    tiles = []
    for u in unsure:
        tile = np.ascontiguousarray(u.press.image[:, :, ::-1])  # BGR for OpenCV
        if u.label is not None:
            centre = (int(round(u.label.x_px)), int(round(u.label.y_px)))
            cv2.circle(tile, centre, int(round(u.label.radius_px)), (0, 255, 255), 1)
            cv2.drawMarker(tile, centre, (0, 255, 255), cv2.MARKER_CROSS, 8, 1)
        cv2.putText(tile, u.press.reldir, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1)  # fmt: skip
        tiles.append(tile)
    if tiles:
        blank = np.zeros_like(tiles[0])
        tiles += [blank] * (-len(tiles) % SHEET_COLUMNS)
        rows = [np.hstack(tiles[i : i + SHEET_COLUMNS]) for i in range(0, len(tiles),
                                                                       SHEET_COLUMNS)]  # fmt: skip
        cv2.imwrite(str(sheet_path), np.vstack(rows))
    return csv_path, sheet_path


def _number(path: Path, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CalibrationDataError(
            f"{path}: line {line}: {name} {text!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise CalibrationDataError(f"{path}: line {line}: {name} must be finite")
    return value


def read_review(path: Path) -> dict[str, CircleLabel]:
    """The presses to label from an edited labels file (``use`` yes), each line checked."""
    if not path.is_file():
        raise CalibrationDataError(f"{path}: no such labels file")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
        header = tuple(rows[0].keys()) if rows else ()
    if rows and not set(COLUMNS) <= set(header):
        raise CalibrationDataError(f"{path}: line 1 must name {','.join(COLUMNS)}")
    labels = {}
    for line, row in enumerate(rows, start=2):
        use = (row.get("use") or "").strip().lower()
        if use not in ("yes", "no"):
            raise CalibrationDataError(f"{path}: line {line}: use must be yes or no, not {use!r}")
        if use == "no":
            continue
        x, y, r = (_number(path, line, k, (row.get(k) or "").strip())
                   for k in ("x_px", "y_px", "radius_px"))  # fmt: skip
        if r < 1.0:
            raise CalibrationDataError(f"{path}: line {line}: radius_px {r} is not a circle")
        labels[row["reldir"].strip()] = CircleLabel(x, y, r)
    return labels


def accept_review(root: Path, labels: dict[str, CircleLabel], known: set[str]) -> list[Path]:
    """Write each reviewed circle as its press's ``label.npz``; a press the catalog does not
    list is an error naming it. Returns the files written."""
    unknown = sorted(set(labels) - known)
    if unknown:
        raise CalibrationDataError(f"{root / REVIEW_CSV}: {unknown[0]!r} is not a press of "
                                   f"{root}/catalog.csv")  # fmt: skip
    written = []
    for reldir, label in labels.items():
        write_label(root / reldir / LABEL, label)
        written.append(root / reldir / LABEL)
    return written
