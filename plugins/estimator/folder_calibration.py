"""Calibrate a gradient model from a real sensor's ball presses (a gs_sdk calibration folder).

Each press is labelled by its ``label.npz`` when it has one, else by the automatic detector
(:mod:`plugins.estimator.press_labels`); presses the detector is unsure of are set aside and
listed, never trained on. A seeded share of the labelled presses is held out: the model is
trained on the rest and its gradient MAE is measured on the held-out ones against their
labels. The result carries an identity (:class:`cell.calibration.CalibrationIdentity`),
written beside the weights. Positions are image pixels, gradients px/px, lengths mm.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cell.calibration import CalibrationIdentity
from plugins.estimator.calibration import CalibrationFrame, fine_tune_cnn, train_lut, train_mlp
from plugins.estimator.calibration_folder import CalibrationFolder, CircleLabel, Press
from plugins.estimator.domain_gate import domain_statistics
from plugins.estimator.gradient_models import GradientModel
from plugins.estimator.press_labels import MIN_AUTO_QUALITY, circle_gradients, detect_circle

#: share of the labelled presses held out for the MAE (at least one)
HELD_OUT_FRACTION = 0.2
#: models calibrated on ball presses: lut and mlp from scratch, the CNN fine-tuned from the
#: shipped weights (few-shot)
FOLDER_MODELS = ("lut", "mlp", "cnn")
#: a recovered ball radius this far (relative) from the declared one is reported
SCALE_TOLERANCE = 0.03


@dataclass(frozen=True)
class LabelledPress:
    press: Press
    label: CircleLabel
    source: str  # "label.npz" or "auto"
    quality: float | None = None


@dataclass(frozen=True)
class UnsurePress:
    press: Press
    label: CircleLabel | None
    quality: float
    reason: str


def label_presses(
    folder: CalibrationFolder, min_quality: float = MIN_AUTO_QUALITY
) -> tuple[list[LabelledPress], list[UnsurePress]]:
    """The presses with a label (from file, or automatic of quality ≥ ``min_quality``) and
    those a person must label, in catalog order."""
    labelled, unsure = [], []
    for press in folder.presses:
        if press.label is not None:
            labelled.append(LabelledPress(press, press.label, "label.npz"))
            continue
        found = detect_circle(press.image, folder.background)
        if found.label is not None and found.quality >= min_quality:
            labelled.append(LabelledPress(press, found.label, "auto", found.quality))
        else:
            reason = found.reason or f"quality {found.quality:.2f} below {min_quality:.2f}"
            unsure.append(UnsurePress(press, found.label, found.quality, reason))
    return labelled, unsure


def held_out_split(count: int, seed: int, fraction: float = HELD_OUT_FRACTION):
    """Seeded ``(train, held out)`` indices of ``count`` presses (at least one of each)."""
    if count < 2:
        raise ValueError(f"{count} labelled press: a calibration needs at least 2")
    order = np.random.default_rng([seed, 71]).permutation(count)
    held = max(1, min(count - 1, round(fraction * count)))
    return sorted(order[held:].tolist()), sorted(order[:held].tolist())


def training_frame(press: LabelledPress, mm_per_pixel: float) -> CalibrationFrame:
    """A labelled press as the trainers take it (gradients of the ball over its circle)."""
    ball_radius_px = press.press.diameter_mm / 2.0 / mm_per_pixel
    gx, gy, mask = circle_gradients(press.press.image.shape, press.label, ball_radius_px)
    centre = (press.label.x_px, press.label.y_px)
    return CalibrationFrame(press.press.image, gx, gy, mask, centre, press.label.radius_px, centre)


def contact_mae(model: GradientModel, frames: list[CalibrationFrame], background) -> float:
    """Mean |predicted − labelled| gradient (px/px) over the labelled contact pixels."""
    errs = []
    for f in frames:
        gx, gy = model.predict(f.image, background)
        contact = f.label_mask & ((f.gx != 0) | (f.gy != 0))
        errs.append(0.5 * (np.abs(gx[contact] - f.gx[contact]).mean()
                           + np.abs(gy[contact] - f.gy[contact]).mean()))  # fmt: skip
    return float(np.mean(errs))


def recovered_ball_radius_px(model: GradientModel, frame: CalibrationFrame, background) -> float:
    """The ball radius (px) the model's gradients imply over the labelled contact: a sphere
    has ``|g| = d / sqrt(R² − d²)`` at distance ``d`` from its centre, so each pixel gives
    ``R = d·sqrt(1 + |g|²)/|g|``; the median over pixels where the slope is clear."""
    gx, gy = model.predict(frame.image, background)
    h, w = gx.shape
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.hypot(cols - frame.true_center_px[0], rows - frame.true_center_px[1])
    g = np.hypot(gx, gy)
    use = frame.label_mask & ((frame.gx != 0) | (frame.gy != 0)) & (g > 0.1) & (d > 3.0)
    if use.sum() < 20:
        return float("nan")
    return float(np.median(d[use] * np.sqrt(1.0 + g[use] ** 2) / g[use]))


@dataclass
class FolderCalibration:
    model: GradientModel
    identity: CalibrationIdentity
    labelled: list[LabelledPress]
    unsure: list[UnsurePress]
    seconds: float


def calibrate_folder(
    folder: CalibrationFolder,
    model: str,
    mm_per_pixel: float,
    seed: int = 0,
    epochs: int = 40,
    serial: str = "unknown",
    steps: int = 300,
    min_quality: float = MIN_AUTO_QUALITY,
    log: Callable[[str], None] | None = None,
) -> FolderCalibration:
    """Label, split, train ``model`` (lut or mlp from scratch for ``epochs``; the CNN
    fine-tuned for ``steps``) and measure it on the held-out presses."""
    if model not in FOLDER_MODELS:
        raise ValueError(f"--from calibrates {', '.join(FOLDER_MODELS)}, not {model!r}")
    started = time.perf_counter()
    labelled, unsure = label_presses(folder, min_quality)
    train_idx, test_idx = held_out_split(len(labelled), seed)
    frames = [training_frame(p, mm_per_pixel) for p in labelled]
    train = [frames[i] for i in train_idx]
    test = [frames[i] for i in test_idx]
    bg = folder.background
    if model == "lut":
        trained, train_mae = train_lut(train, bg)
    elif model == "cnn":
        trained, train_mae = fine_tune_cnn(train, bg, seed, steps, log=log)
    else:
        trained, train_mae = train_mlp(train, bg, seed, epochs, log=log)
    ratios = [recovered_ball_radius_px(trained, f, bg) / (labelled[i].press.diameter_mm / 2.0
              / mm_per_pixel) for i, f in zip(test_idx, test, strict=True)]  # fmt: skip
    identity = CalibrationIdentity(
        model=model,
        sensor_serial=serial,
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        source=str(folder.root),
        mm_per_pixel=mm_per_pixel,
        ball_diameters_mm=sorted({p.press.diameter_mm for p in labelled}),
        presses_trained=len(train),
        presses_held_out=len(test),
        presses_unsure=[u.press.reldir for u in unsure],
        train_mae=float(train_mae),
        held_out_mae=contact_mae(trained, test, bg),
        recovered_radius_ratio=float(np.nanmedian(ratios)),
        frames=domain_statistics(folder.background, [p.press.image for p in labelled]),
    )
    return FolderCalibration(trained, identity, labelled, unsure, time.perf_counter() - started)


def simulated_identity(
    model: str,
    trained: GradientModel,
    frames: list[CalibrationFrame],
    background,
    train_mae: float | None,
    presses: str,
) -> CalibrationIdentity:
    """The identity of a model trained for the simulated Mini, measured on sphere
    ``frames`` it was not trained on (``presses`` says which)."""
    from plugins.estimator.calibration import SPHERE_DIAMETER_MM
    from plugins.sensor.taxim_sensor import MM_PER_PIXEL

    return CalibrationIdentity(
        model=model,
        sensor_serial="simulated GelSight Mini (Taxim)",
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        source=f"sphere presses rendered by Taxim, {presses}",
        mm_per_pixel=MM_PER_PIXEL,
        ball_diameters_mm=[SPHERE_DIAMETER_MM],
        presses_trained=0,
        presses_held_out=len(frames),
        presses_unsure=[],
        train_mae=train_mae,
        held_out_mae=contact_mae(trained, frames, background),
        recovered_radius_ratio=None,
        frames=domain_statistics(background, [f.image for f in frames]),
    )
