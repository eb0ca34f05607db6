"""Simulated GelSight Mini: Taxim renders what lies under the sensor in the simulated world.

Rendering uses the ``taxim`` package (JAX CPU backend) with its bundled
``CALIB_GELSIGHT_MINI`` calibration, at 240×320 pixels of 18.88 / 320 = 0.0590 mm (the Mini's
18.88 × 14.16 mm sensing area; tactile_mnist constants). The calibration's params.json is the
480×640 one at 0.0295 mm/px, i.e. the same field of view at twice the resolution; we override
the sensor block to 240×320 and the matching pixel size (verified by
``tests/test_sensor_sim.py``: a rendered shape's contact lands where it was commanded).

Each frame carries its ``mm_per_pixel`` and, in simulation, the ground truth: the deformed
gel surface Taxim rendered and its gradients.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cell.contracts import PluginContext, SimTruth, TactileFrame, TactileSensor, down
from cell.errors import DeviceError, DeviceTimeoutError
from cell.geometry import SE2
from cell.params import FiniteNonNegative, PluginParams, parse_params
from cell.recipe import ConnectorRecipe
from plugins.sensor.heightmap import FAR_MM, part_height_map
from plugins.sensor.noise import NoiseModel

#: XLA's multi-threaded CPU kernels make Taxim's shadow scatter nondeterministic (measured:
#: about one frame in twelve differs by up to 21 grey levels). Single-threaded XLA is
#: deterministic at the same speed; it must be set before JAX starts its CPU backend.
DETERMINISTIC_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    _flags = os.environ.get("XLA_FLAGS", "") + " " + DETERMINISTIC_XLA_FLAGS
    os.environ["XLA_FLAGS"] = _flags.strip()

HEIGHT_PX, WIDTH_PX = 240, 320
MM_PER_PIXEL = 18.88 / WIDTH_PX


@functools.cache
def enable_compilation_cache() -> Path | None:
    """Keep JAX's compiled Taxim kernels on disk (``$TOUCH2INSERT_JAX_CACHE``, default
    ``~/.cache/touch2insert/jax``; ``off`` disables it), so a new process warms up in about
    6 s instead of 15 s on 2 cores. The executables are keyed by JAX on its version, the XLA
    flags and the computation, so a cached kernel is the one a compile would produce (the
    rendered frames are identical: tests/test_sensor_sim.py)."""
    setting = os.environ.get("TOUCH2INSERT_JAX_CACHE", "")
    if setting.lower() == "off":
        return None
    folder = Path(setting) if setting else Path.home() / ".cache" / "touch2insert" / "jax"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: compile every time, as without the cache
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def taxim_renderer(
    height: int = HEIGHT_PX, width: int = WIDTH_PX, mm_per_pixel: float = MM_PER_PIXEL
):
    """One Taxim instance per process and size (its JIT compile takes a few seconds).

    The cache is keyed on the values, however they were passed: ``taxim_renderer()`` and
    ``taxim_renderer(240, 320, px_mm)`` are the same renderer (an ``lru_cache`` on this
    function itself keys them apart and built, compiled and held a second instance)."""
    return _taxim_renderer(int(height), int(width), float(mm_per_pixel))


@functools.lru_cache(maxsize=4)
def _taxim_renderer(height: int, width: int, mm_per_pixel: float):
    from taxim import CALIB_GELSIGHT_MINI, Taxim

    enable_compilation_cache()
    params = {"sensor": {"h": height, "w": width, "pixmm": mm_per_pixel}}
    return Taxim(calib_folder=CALIB_GELSIGHT_MINI, params=params, backend="jax")


def render(height_map_mm: np.ndarray, press_depth_mm: float, mm_per_pixel: float = MM_PER_PIXEL):
    """Render a height map pressed ``press_depth_mm`` into the gel.

    Returns ``(image uint8 (H, W, 3), gel_height_mm (H, W), contact_mask (H, W))`` where the gel
    height is the indentation (mm, ≥ 0) of the deformed gel surface that was rendered.
    """
    h, w = height_map_mm.shape
    sim = taxim_renderer(h, w, mm_per_pixel)
    img = sim.render(height_map_mm, with_shadow=True, press_depth=press_depth_mm)
    shifted = height_map_mm - height_map_mm.min() - press_depth_mm
    # Taxim keeps its gel model private; this is the very function its renderer calls.
    deformed, mask = sim._TaximJax__compute_gel_pad_deformation(shifted.astype(np.float32))
    gel_height = -np.asarray(deformed, dtype=np.float64)
    image = np.clip(np.asarray(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return image, gel_height, np.asarray(mask)


def render_part(
    recipe: ConnectorRecipe,
    kind: str,
    T_s_part: SE2,
    shape: tuple[int, int] = (HEIGHT_PX, WIDTH_PX),
    mm_per_pixel: float = MM_PER_PIXEL,
):
    """The recipe's ``kind`` ("peg" or "hole") placed at ``T_s_part`` (sensor frame, mm,
    degrees) and pressed at the recipe's press depth: :func:`render`'s ``(image, gel height
    mm, contact mask)`` for a frame of ``shape`` (H, W) pixels of ``mm_per_pixel``. The one
    drawing-to-touch path of the simulated sensor, the benchmark datasets and the
    estimator's forward model."""
    height_map = part_height_map(recipe, kind, T_s_part, shape, mm_per_pixel)
    return render(height_map, recipe.process.press_depth_mm, mm_per_pixel)


def _render_task(_shared: None, job: tuple[np.ndarray, float]) -> tuple[np.ndarray, np.ndarray]:
    image, gel, _ = render(*job)
    return image, gel


def render_many(
    jobs: list[tuple[np.ndarray, float]],
    executor=None,
    progress: Callable[[int], None] | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Render presses ``(height map mm, press depth mm)`` in order: ``(image, gel height)``
    each, here one after another, or as tasks of ``executor`` (:mod:`cell.executor`; the
    renders are the same); ``progress(n)`` is told how many are done."""
    if executor is None or executor.name == "local":
        out = []
        for i, job in enumerate(jobs):
            out.append(_render_task(None, job))
            if progress:
                progress(i + 1)
        return out
    finished = [0]

    def done(_i: int) -> None:
        finished[0] += 1
        if progress:
            progress(finished[0])

    return executor.map(_render_task, None, jobs, done)


def no_contact_image(height: int = HEIGHT_PX, width: int = WIDTH_PX) -> np.ndarray:
    """The rendered background (nothing touching the gel), uint8 (H, W, 3)."""
    sim = taxim_renderer(height, width, MM_PER_PIXEL)
    flat = np.full((height, width), FAR_MM, np.float32)
    img = sim.render(flat, with_shadow=True, press_depth=None)
    return np.clip(np.asarray(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def gradients(gel_height_mm: np.ndarray, mm_per_pixel: float) -> tuple[np.ndarray, np.ndarray]:
    """Gradients (mm per mm = px per px) of a height map along x (columns) and y (rows)."""
    gy, gx = np.gradient(gel_height_mm / mm_per_pixel)
    return gx, gy


class TaximParams(PluginParams):
    """The simulated sensor's noise; the press depth comes from the recipe."""

    pixel_noise_sigma: FiniteNonNegative = 1.0  # grey levels, per pixel
    illumination_drift: FiniteNonNegative = 0.01  # relative, per frame
    exposure_drift: FiniteNonNegative = 0.01  # relative, per frame


class TaximSensor(TactileSensor):
    """The simulated sensor plugin (``taxim_sim``); params: :class:`TaximParams`."""

    Params = TaximParams

    def __init__(self, params: dict[str, Any], context: PluginContext):
        p = parse_params("taxim_sim", TaximParams, params)
        self.recipe = context.recipe
        self.context = context
        if context.world is None:
            raise DeviceError("taxim_sim needs a simulated world (a cell config with simulation:)")
        self.noise = NoiseModel(
            pixel_sigma=p.pixel_noise_sigma,
            illumination_drift=p.illumination_drift,
            exposure_drift=p.exposure_drift,
            rng=np.random.default_rng([context.seed, 1]),
        )
        self._background: np.ndarray | None = None

    @classmethod
    def frame_scale_mm(cls, params: dict[str, Any]) -> float | None:
        return MM_PER_PIXEL

    @classmethod
    def frame_size_px(cls, params: dict[str, Any]) -> tuple[int, int] | None:
        return HEIGHT_PX, WIDTH_PX

    @property
    def world(self):
        """The simulated world of the current cycle."""
        return self.context.world

    def connect(self) -> None:
        taxim_renderer()

    def warm_up(self) -> None:
        """Compile Taxim's JAX functions (about 10 s on 2 cores the first time) by rendering
        the background and one flat press; no noise is drawn, so the cycles are unchanged."""
        if self._background is None:
            self._background = no_contact_image()
        render(np.zeros((HEIGHT_PX, WIDTH_PX)), self.recipe.process.press_depth_mm)

    def health(self) -> dict[str, Any]:
        report: dict[str, Any] = {
            "ok": True,
            "device": "Taxim GelSight Mini (simulated)",
            "px_mm": MM_PER_PIXEL,
        }
        for fault in ("sensor", "sensor_stall"):
            if fault in self.world.faults:
                report.update(ok=False, stream=down(self.world.faults[fault]))
        return report

    def background(self) -> TactileFrame:
        if self._background is None:
            self._background = no_contact_image()
        img = self.noise.apply(self._background)
        return TactileFrame(img, MM_PER_PIXEL, self.world.clock_s, None, None)

    def _dwell(self, seconds: float, period_s: float = 0.004) -> None:
        """Hold the press for ``seconds`` of simulated time, polling the e-stop every
        ``period_s`` (an e-stop ends the press within one period)."""
        steps = max(1, round(seconds / period_s))
        for _ in range(steps):
            self.context.estop.check("taxim_sim: press interrupted")
            self.world.advance(seconds / steps)
        self.context.estop.check("taxim_sim: press interrupted")

    def capture(self, kind: str) -> TactileFrame:
        fault = self.world.faults.get("sensor")
        if fault:
            raise DeviceError(f"taxim_sim: {fault}")
        if "sensor_stall" in self.world.faults:  # waits out its frame timeout, then gives up
            self.world.advance(1.0)
            raise DeviceTimeoutError(
                f"taxim_sim: no frame within 1.0 s ({self.world.faults['sensor_stall']})"
            )
        T_w_s = self.world.T_w_sensor()
        if kind == "peg":
            T_w_part = self.world.T_w_jig
        elif kind == "hole":
            T_w_part = self.world.T_w_hole
        else:
            raise DeviceError(f"taxim_sim: cannot capture {kind!r}")
        T_s_part = T_w_s.inverse() @ T_w_part
        image, gel, mask = render_part(self.recipe, kind, T_s_part)
        gx, gy = gradients(gel, MM_PER_PIXEL)
        truth = SimTruth(gel, gx, gy, mask, T_s_part)
        self._dwell(0.5)  # press, settle, grab (simulated seconds)
        return TactileFrame(self.noise.apply(image), MM_PER_PIXEL, self.world.clock_s, kind, truth)
