"""Estimate from image files: a peg, a hole and a no-contact frame recorded by any GelSight,
through the estimator a cell config names (``cell estimate``).

The frames' pixel size is, in this order: the one given, the calibration's, the cell's
sensor's (its ``frame_scale_mm``). With ``calibration`` (a ``cell calibrate --from``
weights file) the cell's estimator is the touch2insert estimator on that calibration, its
``gradient_model`` and ``weights`` set aside (the calibration names its model). The same
frames, estimator and settings give the estimate ``cell run`` logged, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cell import registry
from cell.calibration import read_identity
from cell.contracts import Estimate, PluginContext, TactileFrame
from cell.errors import CellError, TactileImageError
from cell.recipe import CellConfig, ConnectorRecipe
from cell.touch_policy import half_view_mm, retouch_reason


@dataclass(frozen=True)
class FileEstimate:
    """An estimate from files, with what made it."""

    estimate: Estimate
    estimator: str
    params: dict[str, Any]
    mm_per_pixel: float
    scale_from: str  # "given", "calibration" or "sensor <plugin>"
    #: why the cell would touch again rather than insert on it ("" = it would insert)
    retouch: str = ""
    hole: TactileFrame | None = None  # the hole frame, for the report's overlay

    def as_dict(self) -> dict[str, Any]:
        return {
            "estimator": self.estimator,
            "params": self.params,
            "mm_per_pixel": self.mm_per_pixel,
            "scale_from": self.scale_from,
            "cell_would": "re-touch" if self.retouch else "insert",
            "retouch_reason": self.retouch,
            **self.estimate.as_dict(),
        }


def read_frame(path: Path, kind: str | None, mm_per_pixel: float) -> TactileFrame:
    """An RGB frame from an image file (PNG or JPEG; BGR on disk, as OpenCV writes)."""
    if not Path(path).is_file():
        raise TactileImageError(f"{path}: no such image")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise TactileImageError(f"{path}: not an image OpenCV can read")
    return TactileFrame(np.ascontiguousarray(bgr[:, :, ::-1]), mm_per_pixel, 0.0, kind)


def frame_scale(cell: CellConfig, calibration: Path | None, given: float | None):
    """``(mm per pixel, where it came from, frame size (H, W) px it holds at or None)``; an
    error when nothing says. The size is the cell's sensor's, when the scale is its own."""
    if given is not None:
        return given, "given", None
    if calibration is not None:
        return read_identity(calibration).mm_per_pixel, "calibration", None
    sensor = registry.load("sensor", cell.sensor.plugin)
    params = dict(cell.sensor.params)
    scale = sensor.frame_scale_mm(params)
    if scale is None:
        raise CellError(
            f"the {cell.sensor.plugin} sensor does not say its pixel size: give --mm-per-pixel"
        )
    return scale, f"sensor {cell.sensor.plugin}", sensor.frame_size_px(params)


def check_sensor_size(
    path: Path, shape: tuple[int, int], size: tuple[int, int] | None, scale: float, sensor: str
) -> None:
    """Refuse a frame of ``shape`` (H, W) px other than the ``size`` (H, W) px at which the
    ``sensor``'s pixel size ``scale`` (mm/px) holds (a 640×480 recording of the same view is
    half the pixel size, and every millimetre of the estimate would be twice what it
    should be); None: the sensor does not say, nothing to check."""
    if size is not None and tuple(shape) != tuple(size):
        raise TactileImageError(
            f"{path}: {shape[1]}×{shape[0]} px, but the {sensor} sensor's frames are "
            f"{size[1]}×{size[0]} px at {scale:g} mm/px: give --mm-per-pixel for these frames, "
            "or crop and resize them as the sensor does"
        )


def estimator_settings(cell: CellConfig, calibration: Path | None) -> tuple[str, dict]:
    """The estimator plugin and params to use: the cell's, on ``calibration`` if given."""
    params = dict(cell.estimator.params)
    if calibration is None:
        return cell.estimator.plugin, params
    if cell.estimator.plugin != "touch2insert":
        raise CellError(f"--calibration is for the touch2insert estimator, the cell has "
                        f"{cell.estimator.plugin!r}")  # fmt: skip
    params.pop("gradient_model", None)
    params.pop("weights", None)
    params["calibration"] = str(calibration)
    return "touch2insert", params


def build_estimator(recipe: ConnectorRecipe, cell: CellConfig, calibration: Path | None):
    """The cell's estimator (on ``calibration`` if given), built and connected."""
    name, params = estimator_settings(cell, calibration)
    estimator = registry.load("estimator", name)(dict(params), PluginContext(recipe, 0, None))
    estimator.connect()
    return estimator


def estimate_files(
    peg: Path,
    hole: Path,
    background: Path,
    recipe: ConnectorRecipe,
    cell: CellConfig,
    calibration: Path | None = None,
    mm_per_pixel: float | None = None,
    estimator=None,
) -> FileEstimate:
    """The estimate of the hole's pose from three image files (module doc); ``estimator``:
    one :func:`build_estimator` made for these settings, to reuse over many touches."""
    scale, scale_from, sensor_size = frame_scale(cell, calibration, mm_per_pixel)
    frames = [read_frame(peg, "peg", scale), read_frame(hole, "hole", scale),
              read_frame(background, None, scale)]  # fmt: skip
    shapes = {f.image.shape for f in frames}
    if len(shapes) != 1:
        paths = (peg, hole, background)
        sizes = ", ".join(f"{p} {f.image.shape[1]}×{f.image.shape[0]}"
                          for p, f in zip(paths, frames, strict=True))  # fmt: skip
        raise TactileImageError(f"the three frames must be one size: {sizes}")
    check_sensor_size(peg, frames[0].image.shape[:2], sensor_size, scale, cell.sensor.plugin)
    name, params = estimator_settings(cell, calibration)
    own = estimator is None  # built here, closed here; a caller's is reused as it is
    if estimator is None:
        estimator = build_estimator(recipe, cell, calibration)
    try:
        if hasattr(estimator, "prepare"):  # as the cell does, once it has the background
            estimator.prepare(frames[2])
        estimate = estimator.estimate(*frames)
    finally:
        if own:
            estimator.close()
    why, _ = retouch_reason(estimate, recipe.process, half_view_mm(frames[1]))
    return FileEstimate(estimate, name, params, scale, scale_from, why, frames[1])


def write_report(found: FileEstimate, folder: Path) -> list[Path]:
    """``estimate.json`` (what ``--json`` prints) and ``overlay.png``: the hole frame with
    the hole's cross-section cloud (blue) and the peg's moved by the estimate (red), as the
    paper's Fig. 6 draws them (sensor-frame mm, the image centre at the origin)."""
    import json

    folder.mkdir(parents=True, exist_ok=True)
    doc_path = folder / "estimate.json"
    doc_path.write_text(json.dumps(found.as_dict(), indent=1, default=str) + "\n")
    written = [doc_path]
    if found.hole is None:
        return written
    image = np.ascontiguousarray(found.hole.image[:, :, ::-1])  # BGR for OpenCV
    h, w = image.shape[:2]
    est = found.estimate
    clouds = ((est.hole_points_mm, (255, 80, 0)), (est.placed_peg_points_mm(), (0, 0, 255)))
    for points, colour in clouds:
        for x, y in np.asarray(points, float).reshape(-1, 2):
            col = int(round(x / found.mm_per_pixel + (w - 1) / 2))
            row = int(round(y / found.mm_per_pixel + (h - 1) / 2))
            if 0 <= col < w and 0 <= row < h:
                cv2.circle(image, (col, row), 1, colour, -1)
    overlay = folder / "overlay.png"
    cv2.imwrite(str(overlay), image)
    return [*written, overlay]


@dataclass(frozen=True)
class SessionReplay:
    """One recorded touch re-estimated: the estimate, or why there is none."""

    hole: Path
    found: FileEstimate | None
    refused: str = ""

    def as_dict(self) -> dict[str, Any]:
        doc = self.found.as_dict() if self.found is not None else {"refused": self.refused}
        return {"hole": str(self.hole), **doc}


def replay_session(folder: Path, recipe: ConnectorRecipe | None, cell: CellConfig,
                   calibration: Path | None = None) -> list[SessionReplay]:  # fmt: skip
    """Every hole frame of a recorded session (:mod:`cell.session`) estimated again with
    ``cell``'s estimator (on ``calibration`` if given), at the session's pixel size; the
    recipe is the session's own (by name) unless given."""
    from cell.recipe import load_recipe
    from cell.runner import resolve_recipe
    from cell.session import read_session

    meta, touches = read_session(folder)
    recipe = recipe or load_recipe(resolve_recipe(str(meta.get("recipe", ""))))
    out = []
    estimator = build_estimator(recipe, cell, calibration)  # once for the whole session
    try:
        for t in touches:
            try:
                found = estimate_files(t.peg, t.hole, t.background, recipe, cell, calibration,
                                       float(meta["mm_per_pixel"]), estimator)  # fmt: skip
                out.append(SessionReplay(t.hole, found))
            except CellError as exc:
                out.append(SessionReplay(t.hole, None, str(exc)))
    finally:
        estimator.close()
    return out
