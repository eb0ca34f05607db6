""" "Another sensor", made here: Taxim renders passed through a fixed transform that changes
what differs between two GelSight Minis (LED colours and gains, vignetting, shading contrast,
noise), so calibration can be tested on frames the shipped models never saw.

The transform acts on a clean render and its clean background: the background's channels are
scaled and offset and darkened towards the corners; the contact's difference from the
background is mixed between channels (other LEDs), scaled (another gel's contrast) and
vignetted alike; then pixel noise. :func:`write_ball_presses` writes ball presses in the GelSight
SDK's calibration layout, unlabelled, as ``collect_data`` would, and keeps the rig's truth
(centres, press depths) in ``bench-truth.json`` beside it, which no calibration reads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bench.datasets import TouchDataset
from plugins.estimator.calibration import sphere_height_map
from plugins.estimator.calibration_folder import Press, press_reldir, write_folder
from plugins.sensor.taxim_sensor import (
    HEIGHT_PX,
    MM_PER_PIXEL,
    WIDTH_PX,
    no_contact_image,
    render_many,
)

TRUTH_FILE = "bench-truth.json"


@dataclass(frozen=True)
class SensorTransform:
    """How the other sensor's frames differ from the simulated Mini's (all relative)."""

    gain: tuple[float, float, float] = (0.86, 1.08, 1.18)
    offset: float = 10.0  # grey levels added to the background
    vignetting: float = 0.22  # darkening at the corners (0 = none)
    mixing: tuple[tuple[float, float, float], ...] = (
        (0.80, 0.25, 0.00),
        (0.10, 0.85, 0.10),
        (0.05, 0.20, 0.90),
    )
    contrast: float = 1.35
    pixel_sigma: float = 2.0

    def _vignette(self, h: int, w: int) -> np.ndarray:
        rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((cols - (w - 1) / 2) / (w / 2)) ** 2 + ((rows - (h - 1) / 2) / (h / 2)) ** 2
        return (1.0 - self.vignetting * r2 / 2.0)[..., None]

    def background(self, clean_background: np.ndarray) -> np.ndarray:
        """The other sensor's no-contact frame (float, before noise)."""
        h, w = clean_background.shape[:2]
        bg = clean_background.astype(np.float32) * np.asarray(self.gain, np.float32) + self.offset
        return bg * self._vignette(h, w)

    def apply(self, clean: np.ndarray, clean_background: np.ndarray, rng=None) -> np.ndarray:
        """A clean render seen by the other sensor (uint8 RGB); noise from ``rng`` if given."""
        h, w = clean.shape[:2]
        diff = clean.astype(np.float32) - clean_background.astype(np.float32)
        mixed = diff @ np.asarray(self.mixing, np.float32).T * self.contrast
        out = self.background(clean_background) + mixed * self._vignette(h, w)
        if rng is not None and self.pixel_sigma > 0:
            out = out + rng.normal(0.0, self.pixel_sigma, size=out.shape)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


OTHER_SENSOR = SensorTransform()


def transformed_dataset(ds: TouchDataset, sensor: SensorTransform = OTHER_SENSOR) -> TouchDataset:
    """The same touches seen by the other sensor (the dataset's noise still applies on load)."""
    bg = ds.background_clean
    return replace(
        ds,
        background_clean=sensor.apply(bg, bg),
        peg_image=sensor.apply(ds.peg_image, bg),
        hole_images=np.stack([sensor.apply(im, bg) for im in ds.hole_images]),
    )


def write_ball_presses(
    root: Path,
    count: int,
    seed: int,
    diameter_mm: float = 4.0,
    sensor: SensorTransform = OTHER_SENSOR,
    progress=None,
    executor=None,
) -> Path:
    """``count`` seeded presses of a ball as the other sensor sees them, in the SDK layout
    under ``root`` (background the mean of 10 noisy frames, as ``collect_data``)."""
    rng = np.random.default_rng([seed, 61])
    clean_bg = no_contact_image()
    background = np.mean(
        [sensor.apply(clean_bg, clean_bg, rng).astype(np.float32) for _ in range(10)], axis=0
    )
    margin = 40
    plan = []
    for _ in range(count):
        centre = (rng.uniform(margin, WIDTH_PX - margin), rng.uniform(margin, HEIGHT_PX - margin))
        plan.append((centre, float(rng.uniform(0.3, 1.2))))
    jobs = [(sphere_height_map(c, diameter_mm / 2).astype(np.float32), d) for c, d in plan]
    rendered = render_many(jobs, executor, progress)
    presses = [
        Press(press_reldir(diameter_mm, i), diameter_mm, sensor.apply(image, clean_bg, rng), None)
        for i, (image, _) in enumerate(rendered)
    ]
    write_folder(root, np.clip(background + 0.5, 0, 255).astype(np.uint8), presses)
    truth = {
        "mm_per_pixel": MM_PER_PIXEL,
        "diameter_mm": diameter_mm,
        "presses": [
            {"reldir": p.reldir, "centre_px": list(c), "depth_mm": d}
            for p, (c, d) in zip(presses, plan, strict=True)
        ],
    }
    (root / TRUTH_FILE).write_text(json.dumps(truth, indent=1))
    return root
