"""Seeded estimation benchmark on the simulated sensor, through the plugin interfaces.

Poses follow the paper's real-robot protocol (Δx, Δy ~ U(−a, a) mm, Δθ ~ U(0, 360)°), one
seeded draw per pose ``(seed, i)``; the peg touch sits within the robot's repeatability.
(The paper's 512-pose grid of Table I is a later addition.) Errors respect symmetry.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cell import registry
from cell.contracts import PluginContext
from cell.geometry import SE2, pose_error
from cell.recipe import CellConfig, ConnectorRecipe
from cell.world import SimWorld


@dataclass
class PoseResult:
    """One benchmark pose: truth, estimate, errors (mm, deg) and estimate wall time (s)."""

    truth: SE2
    estimate: SE2 | None
    trans_mm: float
    rot_deg: float
    confidence: float
    seconds: float
    error: str = ""


def estimation_benchmark(
    recipe: ConnectorRecipe,
    cell: CellConfig,
    estimator_name: str,
    poses: int,
    seed: int,
    offset_mm: float = 4.0,
    progress: Callable[[int], None] | None = None,
) -> list[PoseResult]:
    """Render ``poses`` seeded peg/hole pairs with the cell's sensor and estimate each."""
    world = SimWorld(SE2(), SE2(), SE2(), np.random.default_rng(seed))
    ctx = PluginContext(recipe, seed, world)
    sensor = registry.load("sensor", cell.sensor.plugin)(dict(cell.sensor.params), ctx)
    params = cell.estimator.params if estimator_name == cell.estimator.plugin else {}
    estimator = registry.load("estimator", estimator_name)(dict(params), ctx)
    sensor.connect()
    background = sensor.background()
    out = []
    for i in range(poses):
        rng = np.random.default_rng([seed, i])
        world.T_w_jig = SE2(*rng.uniform(-0.02, 0.02, 2), 0.0)
        world.T_w_hole = SE2(*rng.uniform(-offset_mm, offset_mm, 2), float(rng.uniform(0, 360)))
        world.T_w_ee = SE2()  # sensor frame = world frame during both touches
        peg = sensor.capture("peg")
        hole = sensor.capture("hole")
        truth = world.T_w_hole @ world.T_w_jig.inverse()
        t0 = time.perf_counter()
        try:
            est = estimator.estimate(peg, hole, background)
        except Exception as exc:  # a failed estimate is a data point, not a crash
            out.append(
                PoseResult(
                    truth, None, float("nan"), float("nan"), 0.0, time.perf_counter() - t0, str(exc)
                )
            )
        else:
            et, er = pose_error(est.T_sp_sh, truth, recipe.symmetry_deg)
            out.append(
                PoseResult(truth, est.T_sp_sh, et, er, est.confidence, time.perf_counter() - t0)
            )
        if progress:
            progress(i + 1)
    return out


def summarize_errors(results: list[PoseResult]) -> dict[str, float]:
    """Mean, std, 95th percentile and worst of both errors; failures count as misses."""
    t = np.array([r.trans_mm for r in results if not r.error])
    a = np.array([r.rot_deg for r in results if not r.error])
    s = np.array([r.seconds for r in results])

    def stats(x: np.ndarray, key: str) -> dict[str, float]:
        if len(x) == 0:
            return {f"{key}_{k}": float("nan") for k in ("mean", "std", "p95", "max")}
        return {
            f"{key}_mean": float(x.mean()),
            f"{key}_std": float(x.std()),
            f"{key}_p95": float(np.percentile(x, 95)),
            f"{key}_max": float(x.max()),
        }

    return {
        "poses": len(results),
        "failed": sum(bool(r.error) for r in results),
        **stats(t, "trans_mm"),
        **stats(a, "rot_deg"),
        "estimate_s_median": float(np.median(s)),
        "estimate_s_p95": float(np.percentile(s, 95)),
    }


def generate_index(log_dir, runs: int, seed: int) -> None:
    """Append ``runs`` synthetic, well-formed index lines (``cell logs ls`` reads only these)."""
    from datetime import UTC, datetime, timedelta

    from cell import logindex

    rng = np.random.default_rng(seed)
    t0 = datetime(2026, 1, 1, tzinfo=UTC)
    recipes = ["usb_c", "lightning", "audio_jack"]
    for i in range(runs):
        start = t0 + timedelta(seconds=int(i * 30 + rng.integers(0, 10)))
        ok = bool(rng.random() < 0.95)
        logindex.append(
            log_dir,
            {
                "run_id": f"gen-{i:05d}",
                "start": start.isoformat(),
                "end": (start + timedelta(seconds=float(rng.uniform(6, 9)))).isoformat(),
                "recipe": recipes[i % 3],
                "recipe_hash": "0" * 64,
                "outcome": "success" if ok else "failed",
                "cause": "inserted" if ok else "stiffness_insert: missed the chamfer",
                "file": f"gen-{i:05d}.mcap",
                "sha256": "0" * 64,
            },
        )


def time_command(args: list[str], repeats: int) -> list[float]:
    """Wall times (s) of running ``args`` ``repeats`` times."""
    import subprocess

    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True)
        out.append(time.perf_counter() - t0)
    return out
