"""The GelSight SDK's calibration folder (joehjhuang/gs_sdk ``calibration/``), read and written.

Layout, as ``collect_data`` and ``label_data`` leave it::

    CALIB_DIR/background.png                 the no-contact frame (BGR, mean of frames)
    CALIB_DIR/catalog.csv                    header ``experiment_reldir,diameter(mm)``
    CALIB_DIR/<d:.3f>mm/<n>/gelsight.png     one press of a ball of diameter d mm (BGR)
    CALIB_DIR/<d:.3f>mm/<n>/label.npz        the contact circle: ``center`` (x, y px), ``radius`` px

Images are returned RGB, as every frame in this project is (OpenCV reads BGR). Every error
names the file and what is wrong in it (:class:`CalibrationDataError`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cell.errors import CellError
from plugins.estimator.photometric import is_grey

CATALOG = "catalog.csv"
BACKGROUND = "background.png"
PRESS_IMAGE = "gelsight.png"
LABEL = "label.npz"
CATALOG_HEADER = ("experiment_reldir", "diameter(mm)")


class CalibrationDataError(CellError):
    """A calibration folder that cannot be read as the SDK writes it (names file and fault)."""


@dataclass(frozen=True)
class CircleLabel:
    """A press's contact circle in image pixels: centre (x = column, y = row) and radius."""

    x_px: float
    y_px: float
    radius_px: float


@dataclass(frozen=True)
class Press:
    """One press of the catalog: where it is, the ball, its image (RGB) and its label."""

    reldir: str
    diameter_mm: float
    image: np.ndarray
    label: CircleLabel | None


@dataclass(frozen=True)
class CalibrationFolder:
    """A calibration folder's background (RGB uint8) and presses in catalog order."""

    root: Path
    background: np.ndarray
    presses: list[Press]


def read_image(path: Path, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """An RGB uint8 image from ``path`` (PNG/JPEG, BGR on disk), of ``shape`` if given."""
    if not path.is_file():
        raise CalibrationDataError(f"{path}: no such image")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationDataError(f"{path}: not an image OpenCV can read")
    if shape is not None and image.shape != shape:
        raise CalibrationDataError(
            f"{path}: {image.shape[1]}×{image.shape[0]} px, the background is "
            f"{shape[1]}×{shape[0]}: every press must be the background's size"
        )
    if is_grey(image):
        raise CalibrationDataError(
            f"{path}: a grey image (the colour channels equal): a GelSight frame's colours "
            "carry the slopes the calibration learns; record colour frames"
        )
    return np.ascontiguousarray(image[:, :, ::-1])


def write_image(path: Path, image_rgb: np.ndarray) -> None:
    """Write an RGB uint8 image as the SDK does (BGR PNG)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(image_rgb[:, :, ::-1])):
        raise CalibrationDataError(f"{path}: could not be written")


def read_label(path: Path, shape: tuple[int, ...]) -> CircleLabel | None:
    """The circle in ``label.npz`` (None when there is no file); a circle off the image or
    not finite is an error naming the file."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            center = np.asarray(data["center"], dtype=np.float64).ravel()
            radius = float(np.asarray(data["radius"], dtype=np.float64).ravel()[0])
    except (KeyError, ValueError, OSError, IndexError) as exc:
        raise CalibrationDataError(f"{path}: not a label (needs center and radius): {exc}") from exc
    if center.size != 2 or not all(math.isfinite(v) for v in (*center, radius)):
        raise CalibrationDataError(f"{path}: center must be 2 finite numbers and radius finite")
    h, w = shape[:2]
    if not (0 <= center[0] < w and 0 <= center[1] < h) or not 1.0 <= radius <= max(h, w):
        raise CalibrationDataError(
            f"{path}: circle at ({center[0]:.1f}, {center[1]:.1f}) px radius {radius:.1f} px "
            f"is not on the {w}×{h} image"
        )
    return CircleLabel(float(center[0]), float(center[1]), radius)


def write_label(path: Path, label: CircleLabel) -> None:
    """``label.npz`` as ``label_data`` writes it (centre x, y and radius in px)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, center=np.array([label.x_px, label.y_px]), radius=np.array([label.radius_px]))


def read_catalog(root: Path) -> list[tuple[str, float]]:
    """The catalog's rows: (press folder relative to ``root``, ball diameter mm)."""
    path = root / CATALOG
    if not path.is_file():
        raise CalibrationDataError(f"{path}: no catalog (is {root} a gs_sdk calibration folder?)")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(c.strip() for c in rows[0]) != CATALOG_HEADER:
        raise CalibrationDataError(f"{path}: line 1 must be {','.join(CATALOG_HEADER)}")
    out = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        if len(row) != 2:
            raise CalibrationDataError(f"{path}: line {line}: 2 fields expected, got {len(row)}")
        reldir, text = row[0].strip(), row[1].strip()
        try:
            diameter = float(text)
        except ValueError:
            msg = f"{path}: line {line}: diameter {text!r} is not a number"
            raise CalibrationDataError(msg) from None
        if not math.isfinite(diameter) or not 1.0 <= diameter <= 20.0:
            raise CalibrationDataError(
                f"{path}: line {line}: diameter {diameter} mm is not a calibration ball (1–20 mm)"
            )
        if Path(reldir).is_absolute() or ".." in Path(reldir).parts:
            raise CalibrationDataError(f"{path}: line {line}: {reldir!r} is not inside {root}")
        out.append((reldir, diameter))
    if not out:
        raise CalibrationDataError(f"{path}: no presses listed")
    return out


def read_folder(root: Path) -> CalibrationFolder:
    """Read a whole calibration folder (every press of the catalog, labels where present)."""
    root = Path(root)
    if not root.is_dir():
        raise CalibrationDataError(f"{root}: no such folder")
    background = read_image(root / BACKGROUND)
    presses = []
    for reldir, diameter in read_catalog(root):
        image = read_image(root / reldir / PRESS_IMAGE, background.shape)
        label = read_label(root / reldir / LABEL, background.shape)
        presses.append(Press(reldir, diameter, image, label))
    return CalibrationFolder(root, background, presses)


def press_reldir(diameter_mm: float, index: int) -> str:
    """The SDK's folder for press ``index`` of a ball: ``<d:.3f>mm/<n>``."""
    return f"{diameter_mm:.3f}mm/{index}"


def write_folder(root: Path, background: np.ndarray, presses: list[Press]) -> None:
    """Write background, catalog, press images and the labels that exist, as the SDK does."""
    root.mkdir(parents=True, exist_ok=True)
    write_image(root / BACKGROUND, background)
    with (root / CATALOG).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CATALOG_HEADER)
        for p in presses:
            writer.writerow([p.reldir, f"{p.diameter_mm:g}"])
            write_image(root / p.reldir / PRESS_IMAGE, p.image)
            if p.label is not None:
                write_label(root / p.reldir / LABEL, p.label)
