"""Benchmark building blocks: the paper grid, the cached dataset, LUT, baselines, primitives."""

from __future__ import annotations

import numpy as np
import pytest

from bench.datasets import POSE_SETS, edge_poses, paper_grid, random_poses, touch_dataset
from bench.evaluation import gradient_mae
from cell.errors import EstimationError
from cell.geometry import SE2
from plugins.estimator import baselines, primitives
from plugins.estimator.gradient_models import WEIGHTS_DIR, LUTGradientModel, load_model


def test_paper_grid_is_the_512_poses_of_table_one():
    grid = paper_grid()
    assert len(grid) == 512 and len({(p.x_mm, p.y_mm, p.theta_deg) for p in grid}) == 512
    assert {p.x_mm for p in grid} == {-4, -3, -2, -1, 1, 2, 3, 4}
    assert {p.theta_deg for p in grid} == set(range(0, 360, 45))


def test_development_pose_sets_are_seeded_and_span_the_grid_range():
    again = random_poses(77, 48)
    assert random_poses(77, 48) == again and random_poses(78, 48) != again
    xy = np.array([(p.x_mm, p.y_mm) for p in again])
    assert np.abs(xy).max() <= 4.0 and np.abs(xy).max() > 3.5 and np.abs(xy).min() < 0.5
    near_edge = np.array([(p.x_mm, p.y_mm, p.theta_deg) for p in edge_poses(78, 24)])
    assert ((np.abs(near_edge[:, :2]) >= 3.0) & (np.abs(near_edge[:, :2]) <= 4.0)).all()
    assert (np.sign(near_edge[:, :2]) < 0).any() and (np.sign(near_edge[:, :2]) > 0).any()
    assert ((near_edge[:, 2] >= 0) & (near_edge[:, 2] < 360)).all()
    assert POSE_SETS["grid"](1000, 512) == paper_grid()
    assert POSE_SETS["grid"](5, 16) == POSE_SETS["grid"](1000, 16)  # the same subset per seed
    inner = np.array([(p.x_mm, p.y_mm, p.theta_deg) for p in POSE_SETS["inner"](86, 64)])
    assert np.abs(inner[:, :2]).max() <= 2.5 and set(inner[:, 2]) == set(range(0, 360, 45))
    assert not {tuple(p) for p in inner} & {(p.x_mm, p.y_mm, p.theta_deg) for p in paper_grid()}
    lattice = np.array([(p.x_mm, p.y_mm, p.theta_deg) for p in POSE_SETS["edge-lattice"](81, 64)])
    near = np.abs(lattice[:, :2]) >= 3.0
    assert near.any(axis=1).all() and near.all(axis=1).any() and not near.all(axis=1).all()
    assert np.abs(lattice[:, :2]).max() <= 4.0 and set(lattice[:, 2]) == set(range(0, 360, 45))
    assert not {tuple(p) for p in lattice} & {(p.x_mm, p.y_mm, p.theta_deg) for p in paper_grid()}


def test_dataset_cache_hit_gives_identical_noisy_frames(tmp_path, monkeypatch, recipes):
    monkeypatch.setenv("TOUCH2INSERT_CACHE", str(tmp_path))
    poses = [SE2(1.0, -2.0, 45.0)]
    first = touch_dataset(recipes["audio_jack"], poses, seed=3)
    (cached,) = tmp_path.glob("audio_jack-*.npz")
    second = touch_dataset(recipes["audio_jack"], poses, seed=3)
    p1, h1 = first.frames(0)
    p2, h2 = second.frames(0)
    assert np.array_equal(h1.image, h2.image) and np.array_equal(p1.image, p2.image)
    assert h1.truth.T_s_part == poses[0] and h1.truth.gel_height_mm.max() > 0.3
    other_seed = touch_dataset(recipes["audio_jack"], poses, seed=4)
    assert not np.array_equal(other_seed.frames(0)[1].image, h1.image)  # noise follows the seed
    cached.write_bytes(b"torn")  # a damaged cache is re-rendered, never trusted
    assert np.array_equal(
        touch_dataset(recipes["audio_jack"], poses, seed=3).frames(0)[1].image, h1.image
    )


def test_gradient_mae_is_zero_on_truth_and_uses_mm_per_pixel():
    g = np.full((4, 4), 0.5)
    assert gradient_mae(g, g, g, g) == (0.0, 0.0, 0.0, 0.0)
    gx, gy, tx, ty = gradient_mae(g, g, 0 * g, 0 * g)
    assert gx == pytest.approx(0.5 * 18.88 / 320) and tx == pytest.approx(np.degrees(np.arctan(gx)))


def test_lut_round_trips_and_reads_its_bins(tmp_path):
    table = np.zeros((8, 8, 8, 2), np.float32)
    table[4, 4, 4] = (0.0, 0.0)
    table[6, 4, 4] = (0.3, -0.2)  # red +155 grey levels: (155/255 + 1) / 2 × 8 → bin 6
    lut = LUTGradientModel(table)
    bg = np.full((2, 2, 3), 100, np.uint8)
    img = bg.copy()
    img[0, 0, 0] = 255
    gx, gy = lut.predict(img, bg)
    assert gx[0, 0] == pytest.approx(0.3) and gy[0, 0] == pytest.approx(-0.2) and gx[1, 1] == 0
    lut.save(tmp_path / "lut.npz")
    assert np.array_equal(LUTGradientModel.load(tmp_path / "lut.npz").table, lut.table)
    with pytest.raises(Exception, match=r"\(B, B, B, 2\)"):
        LUTGradientModel(np.zeros((8, 8, 2)))


def test_shipped_models_load_by_name_and_unknown_names_are_listed():
    assert load_model("lut").bins == 32
    with pytest.raises(Exception, match=r"unknown gradient model 'resnet'; known: \['cnn'"):
        load_model("resnet")


def test_cnn_predicts_gradients_at_input_resolution_and_round_trips(tmp_path):
    from plugins.estimator.cnn import CNNGradientModel

    model = CNNGradientModel()
    img = np.random.default_rng(2).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    gx, gy = model.predict(img, img)
    assert gx.shape == gy.shape == (240, 320) and np.isfinite(gx).all()
    model.save(tmp_path / "cnn.npz")
    again = CNNGradientModel.load(tmp_path / "cnn.npz")
    assert np.allclose(again.predict(img, img)[0], gx)
    with pytest.raises(Exception, match="multiple of 4"):
        model.predict(img[:238], img[:238])


def test_folded_cnn_computes_the_same_gradients_as_the_trained_net():
    import torch

    from plugins.estimator.cnn import GradientNet, cnn_input
    from plugins.estimator.cnn_inference import FoldedGradientNet

    torch.manual_seed(3)
    net = GradientNet()
    for m in net.modules():  # non-trivial batch-norm statistics, as after training
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    rng = np.random.default_rng(4)
    img, bg = rng.integers(0, 255, (2, 48, 64, 3), dtype=np.uint8)
    x = cnn_input(img, bg)
    with torch.inference_mode():
        ref = net(x.contiguous())
        folded = FoldedGradientNet(net)
        out, from_frames = folded(x), folded.gradients(img, bg)
    assert out.shape == from_frames.shape == ref.shape == (1, 2, 48, 64)
    assert float((out - ref).abs().max()) < 1e-4 * float(ref.abs().max())
    assert float((from_frames - ref).abs().max()) < 1e-4 * float(ref.abs().max())


def test_bfloat16_cnn_stays_within_a_few_thousandths_of_the_float32_gradients():
    import torch

    from plugins.estimator.cnn import CNNGradientModel, cnn_input
    from plugins.estimator.cnn_inference import FoldedGradientNet

    model = CNNGradientModel.load(WEIGHTS_DIR / "cnn.npz")  # the shipped weights
    rng = np.random.default_rng(5)
    bg = rng.integers(90, 110, (48, 64, 3), dtype=np.uint8)
    img = np.clip(bg + rng.normal(0, 25, bg.shape), 0, 255).astype(np.uint8)
    x = cnn_input(img, bg)
    with torch.inference_mode():
        full = FoldedGradientNet(model.net)(x)
        half = FoldedGradientNet(model.net, torch.bfloat16)(x)
    assert half.dtype == torch.float32 and half.shape == full.shape
    # bfloat16 keeps 8 significant bits: close, but not equal
    assert 0.0 < float((half - full).abs().mean()) < 0.01
    model.precision = "float16"
    with pytest.raises(EstimationError, match="precision must be one of"):
        model.predict(img, bg)


def test_cnn_layers_compute_the_same_without_the_fused_kernels(monkeypatch):
    import torch

    from plugins.estimator import cnn_inference
    from plugins.estimator.cnn import CNNGradientModel

    model = CNNGradientModel.load(WEIGHTS_DIR / "cnn.npz")
    rng = np.random.default_rng(6)
    bg = rng.integers(90, 110, (48, 64, 3), dtype=np.uint8)
    img = np.clip(bg + rng.normal(0, 25, bg.shape), 0, 255).astype(np.uint8)
    with torch.inference_mode():
        fused = cnn_inference.FoldedGradientNet(model.net).gradients(img, bg)
        monkeypatch.setattr(cnn_inference, "fused_kernels", lambda dtype=torch.float32: False)
        plain = cnn_inference.FoldedGradientNet(model.net).gradients(img, bg)
    assert float((fused - plain).abs().max()) < 1e-4 * float(plain.abs().max())


def l_shape(T: SE2, sign: float) -> np.ndarray:
    """An L-shaped 1 mm bump (sign +1) or recess (−1) at pose T, (240, 320) mm."""
    rows, cols = np.mgrid[0:240, 0:320]
    mpp = 18.88 / 320
    x, y = (cols - 159.5) * mpp, (rows - 119.5) * mpp
    c, s = np.cos(np.radians(T.theta_deg)), np.sin(np.radians(T.theta_deg))
    u = c * (x - T.x_mm) + s * (y - T.y_mm)
    v = -s * (x - T.x_mm) + c * (y - T.y_mm)
    inside = ((np.abs(u) < 3) & (np.abs(v) < 0.8)) | (
        (np.abs(u - 2.2) < 0.8) & (np.abs(v - 1.5) < 2.3)
    )
    return sign * inside.astype(float)


@pytest.mark.parametrize("truth", [SE2(1.0, -0.5, 0.0), SE2(0.0, 0.0, 30.0)])
def test_feature_match_maps_pixels_to_the_sensor_frame(truth):
    est = baselines.feature_match(l_shape(SE2(), 1.0), l_shape(truth, -1.0), 18.88 / 320)
    assert abs(est.x_mm - truth.x_mm) < 0.2 and abs(est.y_mm - truth.y_mm) < 0.2
    assert abs(est.theta_deg - truth.theta_deg) < 1.0


def test_breaking_points_name_the_first_swept_value_past_the_limit(tmp_path):
    from bench.doc import breaking_points

    csv_path = tmp_path / "sweep.csv"
    csv_path.write_text(
        "connector,parameter,value,hole outside %,poses,failed,trans mean,trans p95,"
        "rot mean,rot p95\n"
        "usb_c,illumination drift,0.0,,16,0,0.11,0.2,0.4,1.1\n"
        "usb_c,illumination drift,0.03,,16,0,0.82,4.5,2.9,18\n"
        "usb_c,illumination drift,0.1,,16,0,4.9,10,25,60\n"
        "usb_c,hole offset x (mm),7.0,9.1,8,0,0.34,0.76,1.0,2.1\n"
        "usb_c,pixel noise (grey),8.0,,16,0,0.13,0.27,0.5,1.2\n"
    )
    text = breaking_points(csv_path, limit_mm=0.2)
    assert "usb_c, illumination drift: breaks at 0.03 (0.82 mm)" in text
    assert "hole offset x (mm): breaks at 7 (0.34 mm, 9.1 % of the hole outside" in text
    assert "pixel noise (grey): holds over the sweep (up to 8)" in text


def test_without_preprocess_registers_raw_clouds_background_included():
    peg = l_shape(SE2(), 1.0)
    same = baselines.without_preprocess(peg, -peg, 18.88 / 320)
    assert abs(same.x_mm) < 0.05 and abs(same.y_mm) < 0.05 and abs(same.theta_deg) < 0.5


@pytest.mark.parametrize("kind", primitives.KINDS)
def test_every_primitive_is_a_pressable_height_map(kind):
    h = primitives.primitive_height_map(kind, np.random.default_rng(1))
    assert h.shape == (240, 320) and np.isfinite(h).all()
    assert h.min() == 0.0 and h.max() > 0.2


def test_benchmarks_doc_quotes_each_command_and_its_table(tmp_path):
    from bench.doc import assemble

    (tmp_path / "estimation.md").write_text("### Estimation\n\n| method |\n|---|\n| x |\n")
    doc = assemble(tmp_path)
    assert "cell bench estimation --model mlp" in doc and "| x |" in doc
    assert "_not run yet" in doc  # reconstruction.md and insertion.md are missing


def test_sweep_measures_how_much_of_the_hole_leaves_the_view(recipes):
    from bench.sweep import fraction_outside

    usb = recipes["usb_c"]
    assert fraction_outside(usb, SE2()) == pytest.approx(0.0)
    assert fraction_outside(usb, SE2(40.0, 0.0, 0.0)) == pytest.approx(1.0)
    assert fraction_outside(usb, SE2(18.88 / 2, 0.0, 0.0)) == pytest.approx(0.5, abs=0.02)


def test_retouch_benchmark_touches_a_cut_opening_again_centred_and_scores_that(
    tmp_path, monkeypatch, recipes
):
    from bench import evaluation as benchmarks
    from bench.evaluation import estimation_errors, retouched_errors, t2i_estimator

    monkeypatch.setenv("TOUCH2INSERT_CACHE", str(tmp_path))
    recipe = recipes["usb_c"]
    # development poses: the first runs 0.6 mm off the view's short side, the second is inside
    ds = touch_dataset(recipe, [SE2(0.5, -3.5, 90.0), SE2(0.5, -1.0, 90.0)], seed=5)
    est = t2i_estimator(recipe, "cnn")

    class TickClock:
        """A clock one second further at every reading: a pose's seconds count its estimates."""

        now = 0.0

        def perf_counter(self) -> float:
            self.now += 1.0
            return self.now

    monkeypatch.setattr(benchmarks, "time", TickClock())
    one = estimation_errors(ds, lambda p, h, b: est.estimate(p, h, b).T_sp_sh, ds.recipe.symmetry)
    two, retouched = retouched_errors(ds, est)
    assert retouched == 1
    assert two[1].trans_mm == pytest.approx(one[1].trans_mm)  # an uncut opening is kept
    assert two[0].trans_mm < 0.1
    # both of the cut pose's estimates are timed, the uncut one's once
    assert [e.seconds for e in one] == [1.0, 1.0] and [e.seconds for e in two] == [2.0, 1.0]
    assert len(list(tmp_path.glob("usb_c-*.npz"))) == 2  # the re-touch is rendered and cached


def test_the_estimation_table_says_why_estimates_failed_grouped_by_the_cells_rule():
    from bench.evaluation import PoseError, failure_notes

    gate = "frames outside the calibration's domain: {}% of the hole contact's pixels"
    errors = [
        PoseError(10.0, 180.0, 0.1, gate.format(16)),
        PoseError(0.05, 0.4, 0.1),
        PoseError(10.0, 180.0, 0.1, gate.format(21)),
        PoseError(10.0, 180.0, 0.1, "only 3 peg points above the height threshold"),
    ]
    notes = failure_notes({("touch2insert[cnn]", "rj45"): errors})
    assert notes == [
        f"failed, rj45 touch2insert[cnn]: 2 × estimate: {gate.format(16)}",
        "failed, rj45 touch2insert[cnn]: 1 × estimate: only 3 peg points above the height "
        "threshold",
    ]
    assert failure_notes({("touch2insert[cnn]", "rj45"): errors[1:2]}) == []


def test_an_off_estimate_the_cell_may_insert_on_counts_as_confidently_wrong_even_cut():
    from bench.evaluation import PoseError

    cut = "hole opening cut by the edge of the view, which cannot hold it whole"
    off_and_cut = PoseError(0.7, 1.0, 0.1, "", None, False, 0.9, cut, True)
    turned_and_cut = PoseError(0.1, 178.0, 0.1, "", None, False, 0.9, cut, True)
    fits = "hole opening cut by the edge of the view, though a view centred on it holds it"
    off_and_refused_cut = PoseError(0.7, 1.0, 0.1, "", None, False, 0.9, fits, False)
    ambiguous = PoseError(0.7, 178.0, 0.1, "", None, False, 0.9, "ambiguous (margin 0.01)", False)
    good = PoseError(0.1, 1.0, 0.1, "", None, True, 0.9, "", True)
    assert off_and_cut.confidently_wrong() and turned_and_cut.confidently_wrong()
    assert not ambiguous.confidently_wrong() and not good.confidently_wrong()
    assert not off_and_refused_cut.confidently_wrong()  # the cell never inserts on it cut


POSES_HEADER = (
    "method,connector,pose,true x mm,true y mm,true theta deg,trans mm,rot deg,confidence,"
    "doubt,insertable,failed,seconds\n"
)


def test_the_acted_on_table_keeps_only_estimates_the_cell_inserts_on_as_they_stand(tmp_path):
    from bench.acted_on import acted_on_table

    poses = tmp_path / "estimation-poses.csv"
    poses.write_text(
        POSES_HEADER + "t2i,slot,0,1,1,0,0.05,0.5,0.9,,True,,0.2\n"
        "t2i,slot,1,1,1,0,0.07,1.5,0.9,,True,,0.2\n"
        "t2i,slot,2,4,4,0,4.4,179.0,0.6,ambiguous: rival turned 179°,False,,0.2\n"
        "t2i,slot,3,4,4,0,0.3,2.0,0.9,hole opening cut by the edge of the view,True,,0.2\n"
        "t2i,slot,4,4,4,0,,,,,,no points,0.2\n"
        "t2i,ring,0,1,1,0,0.02,0.000,0.9,,True,,0.2\n"
    )
    (tmp_path / "estimation.csv").write_text(
        "method,connector,rot mean\nt2i,slot,36.6\nt2i,ring,\n"
    )
    rows = {r["connector"]: r for r in acted_on_table(poses).rows}
    slot = rows["slot"]
    assert slot["poses"] == 5 and slot["inserted as is"] == 2
    assert slot["trans mean"] == pytest.approx(0.06) and slot["trans worst"] == pytest.approx(0.07)
    assert slot["rot mean"] == pytest.approx(1.0) and slot["rot worst"] == pytest.approx(1.5)
    ring = rows["ring"]
    assert ring["inserted as is"] == 1 and ring["rot mean"] is None  # round: no rotation


def test_the_acted_on_table_names_the_file_and_row_it_cannot_read(tmp_path):
    from bench.acted_on import PoseCsvError, acted_on_table

    poses = tmp_path / "estimation-poses.csv"
    poses.write_text(POSES_HEADER + "t2i,slot,0,1,1,0,0.05,half,0.9,,True,,0.2\n")
    with pytest.raises(PoseCsvError, match=r"estimation-poses.csv:2: rot deg = 'half'"):
        acted_on_table(poses)
    poses.write_text("connector,trans mm\nslot,0.1\n")
    with pytest.raises(PoseCsvError, match=r":2: not a per-pose CSV"):
        acted_on_table(poses)


def test_benchmarks_doc_adds_the_acted_on_table_beside_a_per_pose_csv(tmp_path):
    from bench.doc import assemble

    folder = tmp_path / "zeroshot" / "one-touch"
    folder.mkdir(parents=True)
    (folder / "estimation.md").write_text("### Estimation\n\n| method |\n|---|\n| x |\n")
    (folder / "estimation-poses.csv").write_text(
        POSES_HEADER + "t2i,slot,0,1,1,0,0.05,0.5,0.9,,True,,0.2\n"
    )
    doc = assemble(tmp_path)
    assert "the estimates the cell inserts on as they stand" in doc
    assert "| t2i | slot | 1 | 1 | 0.050 |" in doc
