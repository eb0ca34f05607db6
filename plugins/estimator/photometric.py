"""Illumination matching: a touch frame brought to the no-contact frame's brightness.

The gradient models read colour differences between a frame and the no-contact background
(a few grey levels per 0.1 of slope). A change of the LEDs' brightness or of the camera's
exposure between the two frames adds a difference of its own, over the whole view: measured
on the simulated cell (`cell bench estimation --sweep`), a per-channel drift of 3 % between
frames moved estimates by 0.7–0.9 mm. Most of a touch frame is flat gel (untouched around a
peg tip, pressed flat by a housing face), whose colour is the background's times the frame's
gain, so the median ratio frame / background per channel is that gain, whatever the
touched minority does; dividing the frame by it removes the drift.
"""

from __future__ import annotations

import numpy as np

from cell.errors import EstimationError
from plugins.estimator.gradient_models import GradientModel

#: Background pixels darker than this (grey levels, 0–255) carry too little light for a ratio.
MIN_GREY = 20.0
#: A frame whose gain against its background lies outside this range is not the same
#: lighting: the background belongs to another sensor or session, or an LED failed.
GAIN_RANGE = (0.5, 2.0)
#: Every STEP-th row and column is enough for a median of ~19 000 ratios per channel.
STEP = 2


#: grey levels two colour channels must differ by, on a pixel, to count as colour
GREY_TOLERANCE = 2
#: the share of pixels that must show colour for a frame to be a colour frame
MIN_COLOUR_SHARE = 0.01


def is_grey(image: np.ndarray) -> bool:
    """Whether a uint8 (H, W, 3) frame is grey: its three channels (nearly) equal on all
    but :data:`MIN_COLOUR_SHARE` of its pixels. A GelSight frame's colours carry the slopes
    (each LED colour lights the gel from its own side); a grey one, from a camera in a mono
    or Y-only format or a converted file, has lost them."""
    px = image[::STEP, ::STEP].reshape(-1, 3).astype(np.int16)
    spread = px.max(axis=1) - px.min(axis=1)
    return float(np.mean(spread > GREY_TOLERANCE)) < MIN_COLOUR_SHARE


def channel_gains(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Per-channel gain (3,) of ``image`` against ``background`` (both uint8 (H, W, 3)): the
    median of their ratio over the pixels where the background is brighter than
    :data:`MIN_GREY`. Raises EstimationError, naming the channel, when too few pixels are
    lit or the gain is outside :data:`GAIN_RANGE`."""
    frame = image[::STEP, ::STEP].reshape(-1, 3).astype(np.float32)
    base = background[::STEP, ::STEP].reshape(-1, 3).astype(np.float32)
    gains = np.empty(3)
    for c in range(3):
        lit = base[:, c] > MIN_GREY
        if lit.sum() < 0.25 * len(lit):
            raise EstimationError(
                f"background too dark to match illumination: {lit.mean():.0%} of channel {c} "
                f"above {MIN_GREY:g} grey levels"
            )
        gains[c] = float(np.median(frame[lit, c] / base[lit, c]))
        if not GAIN_RANGE[0] <= gains[c] <= GAIN_RANGE[1]:
            raise EstimationError(
                f"frame is {gains[c]:.2f}× as bright as its background in channel {c} (allowed "
                f"{GAIN_RANGE[0]:g}–{GAIN_RANGE[1]:g}): capture a new background, or check the "
                "sensor's LEDs"
            )
    return gains


def match_illumination(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``image`` (uint8 (H, W, 3)) divided by its :func:`channel_gains` against
    ``background``, rounded back to uint8; the background itself is returned as it is."""
    if image is background:
        return image
    GradientModel.check_pair(image, background)
    gains = channel_gains(image, background).astype(np.float32)
    return np.clip(image.astype(np.float32) / gains + 0.5, 0, 255).astype(np.uint8)
