"""Calibrate a gradient model the way a real GelSight is calibrated, on simulated presses.

A 4 mm sphere is pressed at random positions and depths; each frame is labelled from the
press's centre and depth (the annotation an engineer makes by hand on a real sensor) with the
sphere's gradients inside the rigid-contact circle, and flat well away from it. The contact
circle is also detected with OpenCV and its offset from the annotation reported: on Taxim's
renders the shadows bias that detection by several pixels, too much to label with.
No connector geometry is ever used: the estimator stays zero-shot. Everything is seeded.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from plugins.estimator.gradient_models import (
    LUTGradientModel,
    MLPGradientModel,
    PixelMLP,
    mlp_features,
)
from plugins.sensor.noise import NoiseModel
from plugins.sensor.taxim_sensor import (
    HEIGHT_PX,
    MM_PER_PIXEL,
    WIDTH_PX,
    no_contact_image,
    render_many,
)

SPHERE_DIAMETER_MM = 4.0


@dataclass
class CalibrationFrame:
    """One press: the image, its label mask and labels (px/px), and what was detected."""

    image: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    label_mask: np.ndarray
    detected_center_px: tuple[float, float]
    detected_radius_px: float
    true_center_px: tuple[float, float]


def sphere_height_map(center_px: tuple[float, float], radius_mm: float) -> np.ndarray:
    """Height map (H, W) in mm of a sphere whose lowest point is over ``center_px``."""
    rows, cols = np.mgrid[0:HEIGHT_PX, 0:WIDTH_PX]
    d2 = ((cols - center_px[0]) ** 2 + (rows - center_px[1]) ** 2) * MM_PER_PIXEL**2
    inside = d2 < radius_mm**2
    return np.where(inside, radius_mm - np.sqrt(np.clip(radius_mm**2 - d2, 0, None)), radius_mm)


def detect_contact_circle(image: np.ndarray, background: np.ndarray) -> tuple[float, float, float]:
    """Centre (col, row) and radius in px of the contact circle in a sphere press."""
    diff = np.abs(image.astype(np.float32) - background.astype(np.float32)).sum(axis=2)
    blur = cv2.GaussianBlur(diff, (5, 5), 0)
    mask = (blur > max(12.0, 0.25 * float(blur.max()))).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ValueError("no contact found in calibration frame")
    (cx, cy), r = cv2.minEnclosingCircle(max(contours, key=cv2.contourArea))
    return float(cx), float(cy), float(r)


def label_frame(
    image: np.ndarray,
    background: np.ndarray,
    center_px: tuple[float, float],
    depth_mm: float,
    contact_scale: float = 0.4,
    flat_margin_px: float = 35.0,
) -> CalibrationFrame:
    """Label one sphere press from the rig's annotation: where and how deep it pressed.

    On a real sensor the engineer annotates centre and radius by hand; the simulated rig
    knows both. Labels are the sphere's gradients inside the region where the sphere sinks
    deeper than ``contact_scale`` × depth (Taxim's rigid-contact region, so the gel takes the
    sphere's exact shape there), and zero beyond the deformation skirt.
    The OpenCV detection is run too and reported (``detected_*``) as a labelling check.
    """
    cx, cy = center_px
    radius_px = SPHERE_DIAMETER_MM / 2 / MM_PER_PIXEL
    sink_px = (1.0 - contact_scale) * depth_mm / MM_PER_PIXEL
    r_inner = np.sqrt(max(radius_px**2 - (radius_px - sink_px) ** 2, 1.0)) - 1.0
    r_contact = np.sqrt(max(radius_px**2 - (radius_px - depth_mm / MM_PER_PIXEL) ** 2, 1.0))
    rows, cols = np.mgrid[0:HEIGHT_PX, 0:WIDTH_PX].astype(np.float64)
    dx, dy = cols - cx, rows - cy
    d2 = dx**2 + dy**2
    inner = d2 < r_inner**2
    root = np.sqrt(np.clip(radius_px**2 - d2, 1.0, None))
    gx = np.where(inner, -dx / root, 0.0)  # indentation h = sqrt(R² − d²) + const
    gy = np.where(inner, -dy / root, 0.0)
    flat = d2 > (r_contact + flat_margin_px) ** 2
    try:
        dcx, dcy, dr = detect_contact_circle(image, background)
    except ValueError:
        dcx = dcy = dr = float("nan")
    return CalibrationFrame(image, gx, gy, inner | flat, (dcx, dcy), dr, center_px)


def median_detection_error_px(presses: list[CalibrationFrame]) -> float:
    """Median distance (px) between the detected and the annotated contact centre; NaN
    where detection found nothing is left out."""
    err = [
        np.hypot(p.detected_center_px[0] - p.true_center_px[0],
                 p.detected_center_px[1] - p.true_center_px[1])
        for p in presses
    ]  # fmt: skip
    return float(np.nanmedian(err))


def sphere_presses(
    count: int,
    seed: int,
    noise: NoiseModel | None = None,
    progress: Callable[[int], None] | None = None,
    executor=None,
) -> tuple[list[CalibrationFrame], np.ndarray]:
    """Render and label ``count`` seeded sphere presses; returns frames and the background.
    The renders run on ``executor`` (:mod:`cell.executor`) when given; positions, depths and
    noise are drawn here in the same order, so the frames are the same either way."""
    rng = np.random.default_rng([seed, 7])
    noise = noise or NoiseModel(1.0, 0.01, 0.01, np.random.default_rng([seed, 8]))
    background_clean = no_contact_image()
    background = noise.apply(background_clean)
    margin = 40
    plan = []
    for _ in range(count):
        center = (rng.uniform(margin, WIDTH_PX - margin), rng.uniform(margin, HEIGHT_PX - margin))
        plan.append((center, rng.uniform(0.3, 1.2)))
    jobs = [(sphere_height_map(c, SPHERE_DIAMETER_MM / 2).astype(np.float32), d) for c, d in plan]
    rendered = render_many(jobs, executor, progress)
    frames = [label_frame(noise.apply(image), background, center, depth)
              for (image, _), (center, depth) in zip(rendered, plan, strict=True)]  # fmt: skip
    return frames, background


def train_mlp(
    frames: list[CalibrationFrame],
    background: np.ndarray,
    seed: int,
    epochs: int = 60,
    flat_fraction: float = 1.0,
    log: Callable[[str], None] | None = None,
) -> tuple[MLPGradientModel, float]:
    """Fit the MLP with an L1 loss (gs_sdk); returns the model and its final training MAE."""
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 9])
    xs, ys = [], []
    for f in frames:
        feats = mlp_features(f.image, background)
        target = np.stack([f.gx.ravel(), f.gy.ravel()], axis=1).astype(np.float32)
        flat_mask = f.label_mask & (f.gx == 0) & (f.gy == 0)
        contact = np.flatnonzero((f.label_mask & ~flat_mask).ravel())
        flat = np.flatnonzero(flat_mask.ravel())
        flat = rng.choice(
            flat, size=min(len(flat), int(flat_fraction * len(contact)) + 1), replace=False
        )
        idx = np.concatenate([contact, flat])
        xs.append(feats[idx])
        ys.append(target[idx])
    return fit_mlp(np.concatenate(xs), np.concatenate(ys), seed, epochs, log)


def fit_mlp(
    x_np: np.ndarray,
    y_np: np.ndarray,
    seed: int,
    epochs: int = 60,
    log: Callable[[str], None] | None = None,
) -> tuple[MLPGradientModel, float]:
    """Fit the per-pixel MLP to samples (N, 5) → (N, 2) with an L1 loss (gs_sdk)."""
    torch.manual_seed(seed)
    x = torch.from_numpy(np.ascontiguousarray(x_np, dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(y_np, dtype=np.float32))
    module = PixelMLP()
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    loss_fn = nn.L1Loss()
    batch = 4096
    t0 = time.perf_counter()
    mae = float("nan")
    for epoch in range(epochs):
        perm = torch.randperm(len(x))
        total = 0.0
        for start in range(0, len(x), batch):
            sel = perm[start : start + batch]
            opt.zero_grad()
            loss = loss_fn(module(x[sel]), y[sel])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(sel)
        sched.step()
        mae = total / len(x)
        if log and (epoch % 10 == 0 or epoch == epochs - 1):
            log(f"epoch {epoch + 1}/{epochs}: L1 {mae:.4f} ({time.perf_counter() - t0:.0f} s)")
    return MLPGradientModel(module), mae


def train_lut(
    frames: list[CalibrationFrame], background: np.ndarray, bins: int = 32
) -> tuple[LUTGradientModel, float]:
    """Fill Yuan et al.'s table with the mean labelled gradient per colour bin (flat pixels
    included); empty bins copy the nearest filled bin. Returns the model and its training MAE."""
    sums = np.zeros((bins, bins, bins, 2))
    counts = np.zeros((bins, bins, bins))
    for f in frames:
        idx = LUTGradientModel.bin_index(f.image, background, bins)[f.label_mask.ravel()]
        g = np.stack([f.gx.ravel(), f.gy.ravel()], axis=1)[f.label_mask.ravel()]
        np.add.at(sums, (idx[:, 0], idx[:, 1], idx[:, 2]), g)
        np.add.at(counts, (idx[:, 0], idx[:, 1], idx[:, 2]), 1)
    filled = counts > 0
    table = np.zeros_like(sums)
    table[filled] = sums[filled] / counts[filled][:, None]
    empty = np.argwhere(~filled)
    if len(empty):
        full = np.argwhere(filled)
        _, nearest = cKDTree(full).query(empty)
        table[tuple(empty.T)] = table[tuple(full[nearest].T)]
    model = LUTGradientModel(table)
    errs = []
    for f in frames:
        gx, gy = model.predict(f.image, background)
        m = f.label_mask
        errs.append(np.abs(np.stack([gx[m] - f.gx[m], gy[m] - f.gy[m]])).mean())
    return model, float(np.mean(errs))


def train_cnn(
    presses: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    background: np.ndarray,
    seed: int,
    steps: int = 1500,
    batch: int = 8,
    crop: int = 96,
    log: Callable[[str], None] | None = None,
    height_weight: float = 0.0,
):
    """Fit the shrunk ResNet-style CNN on random ``crop``² patches of labelled presses (L1
    weighted by 1 + |g|, plus ``height_weight`` × the L1 of the integrated crop height in
    px; Adam, cosine decay). Returns the model and its MAE (px/px) on the full
    training frames."""
    from plugins.estimator.cnn import CNNGradientModel, GradientNet, cnn_input
    from plugins.estimator.gradient_models import torch_threads
    from plugins.estimator.height_loss import height_l1

    torch_threads(2)
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 34])
    inputs = torch.cat([cnn_input(img, background) for img, _, _ in presses])
    targets = torch.from_numpy(np.stack([np.stack([gx, gy]) for _, gx, gy in presses]))
    net = GradientNet().train()
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    h, w = inputs.shape[2:]
    t0 = time.perf_counter()
    for step in range(steps):
        idx = rng.integers(0, len(presses), batch)
        rows = rng.integers(0, (h - crop) // 4 + 1, batch) * 4
        cols = rng.integers(0, (w - crop) // 4 + 1, batch) * 4
        x = torch.stack(
            [
                inputs[i, :, r : r + crop, c : c + crop]
                for i, r, c in zip(idx, rows, cols, strict=True)
            ]
        )
        y = torch.stack(
            [
                targets[i, :, r : r + crop, c : c + crop]
                for i, r, c in zip(idx, rows, cols, strict=True)
            ]
        )
        opt.zero_grad()
        # L1 weighted by 1 + |g| (steep walls are few pixels but set the integrated height),
        # plus the L1 of the height the crop's gradients integrate to (px)
        pred = net(x)
        loss = ((pred - y).abs() * (1.0 + y.abs())).mean()
        if height_weight:
            loss = loss + height_weight * height_l1(pred, y)
        _optimiser_step(opt, sched, loss, (step, steps, t0), log)
    model = CNNGradientModel(net.eval())
    errs = []
    for img, gx, gy in presses[: min(20, len(presses))]:
        px, py = model.predict(img, background)
        errs.append(0.5 * (np.abs(px - gx).mean() + np.abs(py - gy).mean()))
    return model, float(np.mean(errs))


def _optimiser_step(opt, sched, loss, progress: tuple[int, int, float], log) -> None:
    """Back-propagate ``loss``, step the optimiser and its schedule; every 100 steps (and
    the last) ``log`` the loss. ``progress``: (step, steps, start time)."""
    step, steps, t0 = progress
    loss.backward()
    opt.step()
    sched.step()
    if log and (step % 100 == 0 or step == steps - 1):
        took = time.perf_counter() - t0
        log(f"step {step + 1}/{steps}: loss {loss.item():.4f} ({took:.0f} s)")


def fine_tune_cnn(
    frames: list[CalibrationFrame],
    background: np.ndarray,
    seed: int,
    steps: int = 300,
    batch: int = 8,
    crop: int = 96,
    log: Callable[[str], None] | None = None,
):
    """Few-shot calibration of the shipped CNN on a sensor's own labelled ball presses:
    Adam (lr 5e-4, cosine decay) on ``crop``² patches around each press's contact (the
    centre jittered by a quarter crop), the L1 weighted by 1 + |g| over the labelled pixels
    only (the ring between contact and flat gel has no label). Returns the model and its
    training MAE (px/px) over the labelled pixels."""
    from plugins.estimator.cnn import CNNGradientModel, cnn_input
    from plugins.estimator.gradient_models import load_model, torch_threads

    torch_threads(2)
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 35])
    net = load_model("cnn").net.train()
    inputs = torch.cat([cnn_input(f.image, background) for f in frames])
    targets = torch.from_numpy(
        np.stack([np.stack([f.gx, f.gy]) for f in frames]).astype(np.float32)
    )
    masks = torch.from_numpy(np.stack([f.label_mask for f in frames]).astype(np.float32))
    h, w = inputs.shape[2:]
    opt = torch.optim.Adam(net.parameters(), lr=5e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    t0 = time.perf_counter()
    for step in range(steps):
        idx = rng.integers(0, len(frames), batch)
        jitter = rng.integers(-crop // 4, crop // 4 + 1, (batch, 2))
        corners = []
        for i, (jx, jy) in zip(idx, jitter, strict=True):
            cx, cy = frames[i].true_center_px
            c = int(np.clip(round(cx + jx - crop / 2) // 4 * 4, 0, w - crop))
            r = int(np.clip(round(cy + jy - crop / 2) // 4 * 4, 0, h - crop))
            corners.append((i, r, c))
        x = torch.stack([inputs[i, :, r : r + crop, c : c + crop] for i, r, c in corners])
        y = torch.stack([targets[i, :, r : r + crop, c : c + crop] for i, r, c in corners])
        m = torch.stack([masks[i, r : r + crop, c : c + crop] for i, r, c in corners])[:, None]
        opt.zero_grad()
        loss = ((net(x) - y).abs() * (1.0 + y.abs()) * m).sum() / m.sum().clamp(min=1.0)
        _optimiser_step(opt, sched, loss, (step, steps, t0), log)
    model = CNNGradientModel(net.eval())
    errs = []
    for f in frames[: min(20, len(frames))]:
        gx, gy = model.predict(f.image, background)
        k = f.label_mask
        errs.append(0.5 * (np.abs(gx[k] - f.gx[k]).mean() + np.abs(gy[k] - f.gy[k]).mean()))
    return model, float(np.mean(errs))
