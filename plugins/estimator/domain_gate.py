"""The out-of-domain gate: is a frame like the frames a gradient model was calibrated on?

A model maps colour differences from the background to gradients; it knows only the
sensor it was calibrated on. Each calibration (shipped or made with ``cell calibrate
--from``) records what its frames looked like (:func:`domain_statistics`); before an
estimate, the background and the touch frames are compared with that record and, where
they lie outside it, the estimate is refused with the reason (:func:`domain_problems`):

- **background**: its brightness per channel (another sensor's LEDs, gain or exposure),
  and its shading over a coarse grid (another camera's vignetting, another gel);
- **contact colour**: the share of the contact's pixels whose colour difference from the
  background (a point in RGB, binned) none of the calibration's presses showed: another
  LED set or camera answers a slope with other colours (a ball shows every slope direction,
  so a part's colours lie among a ball's on the same sensor). A ball shows every slope
  direction only around its centre, and the sensor answers a slope with other colours near
  its border, so only contact pixels inside the box of the presses' centres are counted:
  elsewhere the calibration says nothing. The share is pooled over an estimate's touches
  (one sensor), since a hole's steep walls alone show a few unseen colours;
- **contact contrast**: the strongest difference in the frame, against the range the
  calibration's presses spanned (a faint or a saturated touch).

Images are RGB uint8 (H, W, 3); differences in grey levels summed over the channels.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cell.calibration import identity_path, read_identity

#: a background channel mean this far (relative) from the calibration's is another sensor
BACKGROUND_TOLERANCE = 0.12
#: the coarse grid of the shading profile, and how far (relative to the frame's mean) a cell
#: may differ from the calibration's
GRID = 4
SHADING_TOLERANCE = 0.08
#: colour differences are binned per channel in bins this wide (grey levels), from −BIN_RANGE
COLOUR_BIN = 8
BIN_RANGE = 256
#: the share of an estimate's contact pixels (its frames pooled) whose colour bin (or a
#: neighbour) the calibration never showed, above which the frames are refused: halfway
#: between the most its own sensor showed (0.06) and the least a 1.6× stiffer gel showed
#: (0.17) on development poses (random seed 77, 48 per shipped connector; see domain_problems)
UNSEEN_COLOUR_TOLERANCE = 0.11
#: fewer contact pixels than this (inside the presses' box) say nothing about colours
MIN_CONTACT_PIXELS = 50
#: the strongest difference may be this far below the calibration's weakest press (p5), or
#: above its strongest (p95)
CONTRAST_RANGE = (0.2, 3.0)
#: a pixel is contact where its summed difference exceeds this many noise sigmas
CONTACT_SIGMAS = 6.0


def shading_grid(background: np.ndarray) -> np.ndarray:
    """The background's brightness over a GRID×GRID grid, relative to its mean (GRID²,)."""
    grey = background.astype(np.float32).mean(axis=2)
    h, w = grey.shape
    cells = grey[: h // GRID * GRID, : w // GRID * GRID].reshape(GRID, h // GRID, GRID, w // GRID)
    means = cells.mean(axis=(1, 3)).ravel()
    return means / max(float(grey.mean()), 1e-6)


def _difference(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    return image.astype(np.float32) - background.astype(np.float32)


def contact_pixels(diff: np.ndarray) -> np.ndarray:
    """Where a frame's summed |difference| stands above its noise (robust sigma)."""
    total = np.abs(diff).sum(axis=2)
    sigma = float(np.median(np.abs(total - np.median(total)))) * 1.4826 + 1e-6
    return total > np.median(total) + CONTACT_SIGMAS * sigma


def colour_bins(diff: np.ndarray, where: np.ndarray) -> np.ndarray:
    """The colour bin (one int per pixel) of each difference in ``where``."""
    per_side = 2 * BIN_RANGE // COLOUR_BIN
    q = np.clip((diff[where] + BIN_RANGE) // COLOUR_BIN, 0, per_side - 1).astype(np.int64)
    return (q[:, 0] * per_side + q[:, 1]) * per_side + q[:, 2]


def _with_neighbours(bins: np.ndarray) -> np.ndarray:
    """``bins`` and every bin next to one of them (the 27-neighbourhood), sorted unique."""
    per_side = 2 * BIN_RANGE // COLOUR_BIN
    r, g, b = bins // per_side**2, (bins // per_side) % per_side, bins % per_side
    out = []
    for dr in (-1, 0, 1):
        for dg in (-1, 0, 1):
            for db in (-1, 0, 1):
                rr, gg, bb = r + dr, g + dg, b + db
                ok = (rr >= 0) & (gg >= 0) & (bb >= 0) & (rr < per_side) & (gg < per_side)
                ok &= bb < per_side
                out.append(((rr * per_side + gg) * per_side + bb)[ok])
    return np.unique(np.concatenate(out))


def domain_statistics(background: np.ndarray, presses: list[np.ndarray]) -> dict[str, Any]:
    """What a calibration's frames looked like: its background and its presses."""
    bins, peaks = [], []
    centres = []
    for image in presses:
        diff = _difference(image, background)
        where = contact_pixels(diff)
        bins.append(colour_bins(diff, where))
        peaks.append(float(np.abs(diff).sum(axis=2).max()))
        if where.any():  # the median of the contact's pixels: stray border pixels do not move it
            centres.append(np.median(np.argwhere(where), axis=0))
    h, w = background.shape[:2]
    (r0, c0), (r1, c1) = (np.min(centres, 0), np.max(centres, 0)) if centres else ((0, 0), (h, w))
    return {
        "background_mean_rgb": background.reshape(-1, 3)
        .astype(float)
        .mean(axis=0)
        .round(2)
        .tolist(),
        "background_shading": shading_grid(background).astype(float).round(4).tolist(),
        "contact_colour_bins": np.unique(np.concatenate(bins)).tolist(),
        "press_centre_box_px": [int(r0), int(np.ceil(r1)), int(c0), int(np.ceil(c1))],
        "contact_peak_p5_p50_p95": np.percentile(peaks, [5, 50, 95])
        .astype(float)
        .round(1)
        .tolist(),
    }


def _background_problems(domain: dict[str, Any], background: np.ndarray) -> list[str]:
    """Why ``background`` is not the calibration's sensor's: brightness and shading."""
    problems = []
    want = np.asarray(domain["background_mean_rgb"])
    have = background.reshape(-1, 3).mean(axis=0)
    off = np.abs(have - want) / np.maximum(want, 1.0)
    if (off > BACKGROUND_TOLERANCE).any():
        c = int(np.argmax(off))
        problems.append(
            f"the background's {'RGB'[c]} brightness {have[c]:.0f} is {off[c]:.0%} from the "
            f"calibration's {want[c]:.0f} (another sensor, LEDs or exposure)"
        )
    shading = np.abs(shading_grid(background) - np.asarray(domain["background_shading"]))
    if shading.max() > SHADING_TOLERANCE:
        problems.append(
            f"the background's shading differs from the calibration's by {shading.max():.0%} "
            "of its brightness (another camera, gel or lighting)"
        )
    return problems


def _unseen_colours(domain: dict[str, Any], seen: np.ndarray, diff: np.ndarray) -> tuple[int, int]:
    """(contact pixels whose colour bin is not in ``seen``, contact pixels counted) of one
    frame's difference; only pixels inside the box of the presses' centres count."""
    where = contact_pixels(diff)
    if "press_centre_box_px" in domain:  # a record without the box (older): the whole frame
        r0, r1, c0, c1 = domain["press_centre_box_px"]
        inside = np.zeros_like(where)
        inside[r0 : r1 + 1, c0 : c1 + 1] = True
        where &= inside
    if not where.any():
        return 0, 0
    return int((~np.isin(colour_bins(diff, where), seen)).sum()), int(where.sum())


def _contrast_problem(domain: dict[str, Any], diff: np.ndarray, what: str) -> list[str]:
    """Why one frame's strongest difference lies outside the presses' range ([] if not)."""
    p5, _, p95 = domain["contact_peak_p5_p50_p95"]
    peak = float(np.abs(diff).sum(axis=2).max())
    if CONTRAST_RANGE[0] * p5 <= peak <= CONTRAST_RANGE[1] * p95:
        return []
    return [
        f"the {what} frame's strongest difference {peak:.0f} grey levels from the "
        f"background is outside what the calibration's presses covered ({p5:.0f}–{p95:.0f}"
        f"; {'no contact, or too light a press' if peak < p5 else 'saturated'})"
    ]


def domain_problems(domain: dict[str, Any], frames: Sequence[tuple[str, np.ndarray]],
                    background: np.ndarray) -> list[str]:  # fmt: skip
    """Why the touches ``frames`` ((kind, image) pairs, one estimate's) and their background
    lie outside ``domain`` ([] when they do not): one sentence per check that fails.

    The colour check pools the frames' contact pixels: it asks whether the *sensor* answers
    slopes with the calibration's colours, and the frames of one estimate share a sensor. A
    hole frame alone can be a poor witness: its opening's walls are steeper than a ball's
    slopes near its rim, and where they lie in the box of the presses' centres a few of
    their colours are unseen on the calibration's own sensor (development poses, random seed
    77, 48 per shipped connector: up to 13 % of a hole frame, up to 6 % pooled; the same
    poses with a 1.6× stiffer gel: at least 10 % of a hole frame, at least 17 % pooled).
    """
    problems = _background_problems(domain, background)
    contrast: list[str] = []
    seen = _with_neighbours(np.asarray(domain["contact_colour_bins"], np.int64))  # once
    unseen = counted = 0
    shares = []
    for what, image in frames:
        diff = _difference(image, background)
        u, n = _unseen_colours(domain, seen, diff)
        unseen, counted = unseen + u, counted + n
        if n:
            shares.append(f"{what} {u / n:.0%}")
        contrast += _contrast_problem(domain, diff, what)
    if counted >= MIN_CONTACT_PIXELS and unseen / counted > UNSEEN_COLOUR_TOLERANCE:
        problems.append(
            f"{unseen / counted:.0%} of the touches' contact pixels ({', '.join(shares)}) have "
            "colours the calibration's presses never showed (other LEDs, camera or gel)"
        )
    return problems + contrast


#: the statistics a domain record must hold for the gate
DOMAIN_KEYS = ("background_mean_rgb", "background_shading", "contact_colour_bins",
               "contact_peak_p5_p50_p95")  # fmt: skip


def model_domain(weights: Path) -> dict[str, Any] | None:
    """The domain record in the identity beside ``weights``; None when the weights have no
    identity (weights made before identities, or by hand): the gate is then off."""
    if not identity_path(weights).is_file():
        return None
    frames = read_identity(weights).frames
    return frames if all(k in frames for k in DOMAIN_KEYS) else None
