"""Generic calibration shapes pressed into the simulated gel (never a connector).

The paper trains its gradient network on simulated presses of spheres plus generic
primitives, approximating holes by cylinders. Each shape is a height map (H, W) in mm above
its lowest point (0 touches the gel first), anti-aliased over one pixel:

- ``sphere``: radius 1.5–3 mm;
- ``punch``: a flat-ended cylinder, radius 1–4 mm;
- ``box``: a flat-ended rounded rectangle, 1.5–8 × 1–4 mm, any rotation;
- ``ridge``: a lying cylinder, radius 1–3 mm, any direction;
- ``plate``: a flat face with a round or rectangular opening (a generic hole), 1–5 mm; in
  half of them an island (a boss) stands in the opening, set back 0.3–2 mm;
- ``tube``: a hollow punch, the end of a round or rectangular tube, 1.5–8 mm across with a
  0.2–1 mm wall and its bore 0.2–2 mm deep (steep inner walls and their shadows);
- ``bumps``: 2–6 random smooth Gaussian bumps.

Labels are the deformed-gel gradients Taxim renders (simulation truth), at every pixel.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from plugins.sensor.heightmap import FAR_MM
from plugins.sensor.taxim_sensor import HEIGHT_PX, MM_PER_PIXEL, WIDTH_PX

KINDS = ("sphere", "punch", "box", "ridge", "plate", "tube", "bumps")


def _grid(rng: np.random.Generator, margin_mm: float = 2.0):
    """Sensor-frame x, y (mm) of every pixel, centred on a random point of the view."""
    rows, cols = np.mgrid[0:HEIGHT_PX, 0:WIDTH_PX].astype(np.float64)
    x = (cols - (WIDTH_PX - 1) / 2) * MM_PER_PIXEL
    y = (rows - (HEIGHT_PX - 1) / 2) * MM_PER_PIXEL
    half_w = WIDTH_PX * MM_PER_PIXEL / 2 - margin_mm
    half_h = HEIGHT_PX * MM_PER_PIXEL / 2 - margin_mm
    cx, cy = rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h)
    return x - cx, y - cy


def _step(sdf: np.ndarray, inside: float | np.ndarray, outside: float | np.ndarray):
    """Blend inside (sdf < 0) to outside over one pixel."""
    t = np.clip(0.5 + sdf / MM_PER_PIXEL, 0.0, 1.0)
    return inside * (1 - t) + outside * t


def _box_sdf(u, v, a: float, b: float, r: float):
    """Signed distance (mm) to a rounded rectangle of half sides ``a``, ``b``, corner ``r``."""
    qx, qy = np.abs(u) - a + r, np.abs(v) - b + r
    return np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0) - r


def _outline_sdf(x, y, angle: float, rng: np.random.Generator, inset_mm: float = 0.0):
    """A random round or rounded-rectangle outline and the same outline inset by
    ``inset_mm`` (returns both signed distances, mm)."""
    if rng.uniform() < 0.4:
        r = rng.uniform(0.75, 3.0)
        d = np.hypot(x, y)
        return d - r, d - (r - inset_mm)
    u, v = _rotate(x, y, angle)
    a, b = rng.uniform(0.75, 4.0), rng.uniform(0.5, 2.0)
    rr = rng.uniform(0.0, min(a, b) * 0.8)
    inner = _box_sdf(u, v, max(a - inset_mm, 0.05), max(b - inset_mm, 0.05), max(rr - inset_mm, 0))
    return _box_sdf(u, v, a, b, rr), inner


def _rotate(x, y, angle):
    c, s = np.cos(angle), np.sin(angle)
    return c * x + s * y, -s * x + c * y


def primitive_height_map(kind: str, rng: np.random.Generator) -> np.ndarray:
    """One seeded primitive's height map (H, W), mm, float32."""
    x, y = _grid(rng)
    angle = rng.uniform(0, np.pi)
    if kind == "sphere":
        r = rng.uniform(1.5, 3.0)
        d2 = x**2 + y**2
        h = np.where(d2 < r**2, r - np.sqrt(np.clip(r**2 - d2, 0, None)), r)
    elif kind == "punch":
        r = rng.uniform(1.0, 4.0)
        h = _step(np.hypot(x, y) - r, 0.0, FAR_MM)
    elif kind == "box":
        u, v = _rotate(x, y, angle)
        a, b, rr = rng.uniform(0.75, 4.0), rng.uniform(0.5, 2.0), rng.uniform(0.0, 0.5)
        h = _step(_box_sdf(u, v, a, b, rr), 0.0, FAR_MM)
    elif kind == "ridge":
        r = rng.uniform(1.0, 3.0)
        _, v = _rotate(x, y, angle)
        h = np.where(np.abs(v) < r, r - np.sqrt(np.clip(r**2 - v**2, 0, None)), r)
        h = np.minimum(h, FAR_MM)
    elif kind == "plate":
        depth = rng.uniform(1.0, FAR_MM)
        if rng.uniform() < 0.5:
            sdf = np.hypot(x, y) - rng.uniform(1.0, 4.0)
        else:
            u, v = _rotate(x, y, angle)
            sdf = np.maximum(np.abs(u) - rng.uniform(1.0, 5.0), np.abs(v) - rng.uniform(0.5, 2.5))
        h = _step(sdf, depth, 0.0)
        if rng.uniform() < 0.5:  # an island (boss) set back in the opening
            shrink = rng.uniform(0.3, 0.7)
            island = _box_sdf(*_rotate(x, y, angle), *(shrink * rng.uniform(0.5, 2.0, 2)), 0.1)
            h = _step(island, min(depth, rng.uniform(0.3, 2.0)), h)
    elif kind == "tube":
        wall = rng.uniform(0.2, 1.0)
        outer, inner = _outline_sdf(x, y, angle, rng, inset_mm=wall)
        bore = _step(inner, rng.uniform(0.2, 2.0), 0.0)
        h = _step(outer, bore, FAR_MM)
    elif kind == "bumps":
        h = np.zeros_like(x)
        for _ in range(rng.integers(2, 7)):
            bx, by = rng.uniform(-6, 6), rng.uniform(-4, 4)
            s, a = rng.uniform(0.6, 2.0), rng.uniform(0.3, 1.5)
            h += a * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * s**2))
        h = h.max() - h
    else:
        raise ValueError(f"unknown primitive {kind!r}; known: {KINDS}")
    return (h - h.min()).astype(np.float32)


def primitive_presses(
    count: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
    executor=None,
) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """``count`` seeded presses (kinds in turn), rendered and noised like the sensor; the
    renders run on ``executor`` (:mod:`cell.executor`) when given, the same presses.

    Returns ``[(image uint8 (H, W, 3), gx, gy)]`` with gradients in px/px, and the (noisy)
    no-contact background.
    """
    from plugins.sensor.noise import NoiseModel
    from plugins.sensor.taxim_sensor import gradients, no_contact_image, render_many

    rng = np.random.default_rng([seed, 31])
    noise = NoiseModel(1.0, 0.01, 0.01, np.random.default_rng([seed, 32]))
    background = noise.apply(no_contact_image())
    jobs = []
    for i in range(count):  # every draw in the order it always was: shapes, then the depth
        hm = primitive_height_map(KINDS[i % len(KINDS)], rng)
        jobs.append((hm, float(rng.uniform(0.3, 1.2))))
    out = []
    for image, gel in render_many(jobs, executor, progress):
        gx, gy = gradients(gel, MM_PER_PIXEL)
        out.append((noise.apply(image), gx.astype(np.float32), gy.astype(np.float32)))
    return out, background
