"""Executors: the estimation benchmark's table is the same run here or as Ray tasks (a local
Ray instance with 2 CPUs on loopback), row for row and digit for digit but the timings."""

from __future__ import annotations

import pytest

from bench.estimation_tasks import chunks
from bench.evaluation import estimation_table
from bench.executors import result_rows
from cell.executor import LocalExecutor, make_executor
from cell.geometry import SE2


def _square(shared: int, item: int) -> int:
    return shared * item * item


def test_chunks_cover_every_pose_once_in_order():
    for n, count in ((10, 3), (3, 8), (512, 8), (1, 1)):
        parts = chunks(n, count)
        assert [i for c in parts for i in c] == list(range(n))
        assert len(parts) == min(n, count)
        assert max(map(len, parts)) - min(map(len, parts)) <= 1


def test_the_local_executor_returns_results_in_order_and_reports_each():
    seen: list[int] = []
    assert LocalExecutor().map(_square, 2, [3, 1, 2], seen.append) == [18, 2, 8]
    assert seen == [0, 1, 2]


def test_an_unknown_executor_or_an_address_without_ray_is_refused():
    with pytest.raises(ValueError, match="no executor 'dask'"):
        make_executor("dask")
    with pytest.raises(ValueError, match="--address is for --executor ray"):
        make_executor("local", "ray://10.0.0.1:10001")


@pytest.fixture(scope="module")
def ray_executor():
    """One local Ray instance (2 CPUs, loopback) for the module's tests."""
    with make_executor("ray", num_cpus=2) as executor:
        assert executor.cpus == 2
        yield executor


def _niceness(_shared: None, _item: int) -> int:
    import os

    return os.nice(0)


def test_ray_workers_run_at_the_drivers_priority_not_niced_below_other_processes(ray_executor):
    import os

    # niced, the workers that do all the work starve beside any other process on the machine
    assert ray_executor.map(_niceness, None, [0, 1]) == [os.nice(0)] * 2


def test_the_estimation_table_on_ray_is_the_local_one(recipes, ray_executor):
    from bench.datasets import touch_dataset

    poses = [SE2(1.5, -2.0, 30.0), SE2(-3.0, 1.0, 200.0), SE2(0.5, 3.5, 95.0),
             SE2(3.8, 3.8, 300.0), SE2(-1.0, -0.5, 10.0)]  # fmt: skip
    datasets = [touch_dataset(recipes["usb_c"], poses, seed=21)]
    methods = ["touch2insert", "touch2insert+retouch", "gt-height"]
    local, _ = estimation_table(datasets, methods, ["cnn"], "float32", "t")
    distributed, results = estimation_table(datasets, methods, ["cnn"], "float32", "t",
                                            executor=ray_executor)  # fmt: skip
    assert result_rows(distributed) == result_rows(local)
    assert len(results[("touch2insert[cnn]", "usb_c")]) == len(poses)


def test_calibration_presses_rendered_on_ray_are_the_local_ones(ray_executor):
    import numpy as np

    from plugins.estimator.calibration import sphere_presses
    from plugins.estimator.primitives import primitive_presses

    spheres, bg = sphere_presses(3, seed=4)
    shapes, shapes_bg = primitive_presses(3, seed=4)
    ray_spheres, ray_bg = sphere_presses(3, seed=4, executor=ray_executor)
    ray_shapes, _ = primitive_presses(3, seed=4, executor=ray_executor)
    assert np.array_equal(bg, ray_bg)
    for a, b in zip(spheres, ray_spheres, strict=True):
        assert np.array_equal(a.image, b.image) and a.true_center_px == b.true_center_px
        assert np.array_equal(a.gx, b.gx)
    for a, b in zip(shapes, ray_shapes, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(shapes[0][0], shapes_bg)  # a press, not the background


def test_the_insertion_table_on_ray_is_the_local_one(tmp_path, ray_executor):
    from bench.evaluation import insertion_table
    from tests.conftest import CONNECTORS, SIM_CELL

    def table(executor=None):
        rows = insertion_table([CONNECTORS / "audio_jack.yaml"], SIM_CELL, ["touch2insert"], 4,
                               3, tmp_path / "logs", executor=executor).rows  # fmt: skip
        return [{k: v for k, v in r.items() if k != "median estimate s"} for r in rows]

    local = table()
    assert table(ray_executor) == local
    assert local[0]["cycles"] == 4


def test_the_reconstruction_table_on_ray_is_the_local_one(recipes, ray_executor):
    from bench.datasets import touch_dataset
    from bench.evaluation import reconstruction_table

    poses = [SE2(1.0, -2.0, 45.0), SE2(-3.0, 1.0, 180.0), SE2(2.0, 3.0, 270.0)]
    datasets = [touch_dataset(recipes["usb_c"], poses, seed=21)]
    ticks: list[int] = []
    local = reconstruction_table(datasets, ["lut", "mlp"])
    distributed = reconstruction_table(datasets, ["lut", "mlp"], lambda: ticks.append(1),
                                       ray_executor)  # fmt: skip
    assert distributed.rows == local.rows
    assert [(r["part"], r["frames"]) for r in local.rows] == [("peg", 1)] * 2 + [("hole", 3)] * 2
    assert len(ticks) == 1 + len(poses)  # each frame reported once


def test_the_sweep_on_ray_is_the_local_one(recipes, ray_executor, monkeypatch):
    import bench.sweep as sweep
    from bench.datasets import paper_grid

    # one value per nuisance, on 3 of the grid's poses: the same code path, a CI-sized cost
    monkeypatch.setattr(sweep, "paper_grid", lambda: paper_grid()[:3])
    for name, values in (("NOISE_SIGMA", (2.0,)), ("ILLUMINATION", (0.05,)),
                         ("PRESS_DEPTH_MM", (0.8,)), ("VIEW_OFFSET_MM", (6.0,))):  # fmt: skip
        monkeypatch.setattr(sweep, name, values)
    local, series = sweep.sweep_table([recipes["audio_jack"]], seed=5, model="lut")
    distributed, ray_series = sweep.sweep_table([recipes["audio_jack"]], 5, "lut", None,
                                                ray_executor)  # fmt: skip
    assert distributed.rows == local.rows and ray_series == series
    assert [r["poses"] for r in local.rows] == [3, 3, 3, 8]
