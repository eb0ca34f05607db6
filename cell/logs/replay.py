"""Re-run estimation (and, in simulation, the insertion) on a run log's tactile frames.

With the same software and estimator the logged estimate is reproduced exactly (the frames
are stored losslessly). With another estimator, recipe or cell the two are put side by
side. The simulated insertion is replayed through the robot plugin's contact model at the
pose the new estimate would have commanded (without the robot's repeatability noise).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap_protobuf.decoder import DecoderFactory

from cell import registry
from cell.contracts import Estimate, PluginContext, SimTruth, TactileFrame
from cell.errors import CellError, LogError
from cell.geometry import SE2, ee_target, pose_error
from cell.logs import topics
from cell.logs.read import RunLog, read_log
from cell.recipe import CellConfig, ConnectorRecipe, from_text, load_cell, load_recipe
from cell.touch_policy import TouchState, half_view_mm, next_step, retouch_reason


@dataclass
class ReplayResult:
    """Logged versus replayed estimate (and outcome, in simulation) of one log."""

    file: str
    estimator: str
    logged: dict[str, Any] | None
    replayed: dict[str, Any] | None
    identical: bool
    logged_outcome: str
    replayed_outcome: str | None
    logged_error: tuple[float, float] | None
    replayed_error: tuple[float, float] | None
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        """The result as ``cell replay --json`` prints it (errors as [mm, degrees])."""
        return {
            "log": self.file,
            "logged": self.logged,
            "replayed": self.replayed,
            "identical": self.identical,
            "logged_error": self.logged_error,
            "replayed_error": self.replayed_error,
            "logged_outcome": self.logged_outcome,
            "replayed_outcome": self.replayed_outcome,
            "note": self.note,
        }


def replay_or_refusal(settings: tuple, path: Path) -> tuple[ReplayResult | None, str]:
    """One log's replay as an executor task (:mod:`cell.executor`): ``settings`` are
    :func:`replay_log`'s estimator, recipe and cell; returns (the result, "") or (None, why
    the log could not be replayed)."""
    try:
        return replay_log(path, *settings), ""
    except CellError as exc:
        return None, str(exc)


def changed_decision(r: ReplayResult) -> bool:
    """Whether the replay decided otherwise than the logged run: another outcome, or an
    estimate where there was a refusal (or the other way round)."""
    if r.replayed_outcome is not None and r.replayed_outcome != r.logged_outcome:
        return True
    return (r.logged is None) != (r.replayed is None)


def logs_to_replay(paths: list[Path], failed_only: bool = False) -> list[Path]:
    """The log files ``paths`` name: files as given; a folder's indexed logs (only the failed
    ones with ``failed_only``), or every ``.mcap`` in it when it has no index; a folder with
    neither (a fleet's tree) stands for every log folder under it, in path order."""
    from cell.logs import index as logindex

    files: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            files.append(p)
            continue
        if not (p / logindex.INDEX_NAME).exists() and not any(p.glob("*.mcap")):
            under = sorted(x.parent for x in p.rglob(logindex.INDEX_NAME))
            files += logs_to_replay(under, failed_only) if under else []
            continue
        from cell.logs import pruned as ledger

        entries, gone = logindex.read(p), ledger.read(p)  # a pruned log is not there to replay
        wanted = [e for e in entries if not failed_only or e.get("outcome") != "success"]
        names = [e["file"] for e in wanted if e["file"] not in gone]
        if not entries:  # no index: every finished log in the folder
            names = sorted(f.name for f in p.glob("*.mcap"))
        files += [p / n for n in names]
    return files


def _pose(d: dict[str, float]) -> SE2:
    return SE2(d["x_mm"], d["y_mm"], d["theta_deg"])


def image_pixels(schema_name: str, img, where) -> np.ndarray:
    """The RGB pixels (H, W, 3, uint8) of a logged image: a ``foxglove.CompressedImage`` (PNG,
    today's logs) or a ``foxglove.RawImage`` (rgb8, older logs)."""
    if schema_name == "foxglove.CompressedImage":
        import cv2

        if img.format != "png":
            raise LogError(f"{where}: tactile image format {img.format!r}, expected png")
        bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise LogError(f"{where}: a tactile image is not a readable PNG")
        return np.ascontiguousarray(bgr[..., ::-1])
    if img.encoding != "rgb8" or len(img.data) != img.height * img.width * 3:
        raise LogError(f"{where}: a tactile image is not {img.width}×{img.height} rgb8")
    return np.frombuffer(img.data, np.uint8).reshape(img.height, img.width, 3).copy()


def logged_frames(log: RunLog, hole_from_last: int = 1) -> dict[str, TactileFrame]:
    """The last peg and background frames of a log and its ``hole_from_last``-th hole frame
    from the end (1: the last), with their logged scale; a hole frame it lacks is left out."""
    decode = DecoderFactory()
    scales = {m.json()["kind"]: m.json()["mm_per_pixel"] for m in log.topic(topics.TACTILE_INFO)}
    out = {}
    for kind, topic in (
        ("peg", topics.TACTILE_PEG),
        ("hole", topics.TACTILE_HOLE),
        ("background", topics.TACTILE_BACKGROUND),
    ):
        msgs = log.topic(topic)
        back = hole_from_last if kind == "hole" else 1
        if len(msgs) < back:
            continue
        m = msgs[-back]
        schema = next(s for s in log.schemas.values() if s.name == m.schema)
        pixels = image_pixels(schema.name, decode.decoder_for("protobuf", schema)(m.data), log.path)
        if kind not in scales:
            raise LogError(f"{log.path}: no scale logged for the {kind} frame")
        out[kind] = TactileFrame(
            pixels, scales[kind], m.log_time_ns / 1e9, None if kind == "background" else kind
        )
    return out


def _recipe_and_cell(
    log: RunLog, path: str | Path, recipe_file: Path | None, cell_file: Path | None
) -> tuple[ConnectorRecipe, CellConfig]:
    """The recipe and cell config to replay with: the given files, else the log's own."""
    recipe: ConnectorRecipe = (
        load_recipe(recipe_file)
        if recipe_file
        else from_text(
            log.attachments.get("recipe.yaml", b""), f"{path}#recipe.yaml", ConnectorRecipe
        )
    )
    cell: CellConfig = (
        load_cell(cell_file)
        if cell_file
        else from_text(log.attachments.get("cell.yaml", b""), f"{path}#cell.yaml", CellConfig)
    )
    return recipe, cell


def _replayed_insertion(
    log: RunLog, recipe: ConnectorRecipe, cell: CellConfig, new, truth: dict, hole: TactileFrame
) -> tuple[str | None, str]:
    """The simulated insertion at the replayed estimate (SIMULATION TRUTH of the logged hole),
    and a note; (None, "") when the cell's robot has no insertion model or the log no frames.
    An estimate the cell would re-touch on says so instead: those frames were never taken."""
    frames_msgs = log.topic(topics.FRAMES)
    robot_cls = registry.load("robot", cell.robot.plugin)
    if not frames_msgs or not hasattr(robot_cls, "insertion_at"):
        return None, ""
    fr = frames_msgs[-1].json()
    _, T_w_ee = ee_target(
        _pose(fr["T_w_sh"]), new.T_sp_sh, _pose(fr["T_sp_p"]), _pose(fr["T_p_ee"])
    )
    T_h_p = _pose(truth["T_w_hole"]).inverse() @ T_w_ee @ _pose(truth["T_ee_p"])
    out = robot_cls.insertion_at(recipe, T_h_p, cell.robot.params)
    why, _ = retouch_reason(new, recipe.process, half_view_mm(hole))
    if why:
        note = "the replayed estimate would have re-touched; the frames of that re-touch do not "
        return f"re-touch ({why})", note + "exist in the log"
    return ("success" if out.success else f"failed: {out.cause}"), ""


def _replayed_reversal(
    log: RunLog, recipe: ConnectorRecipe, est_plugin, frames: dict, last: Estimate
) -> Estimate:
    """A logged reversal replayed as the cell ran it: the hole touch before the last (the
    first of the pair whose mean was inserted on, the second pair's if the first disagreed)
    re-estimated and fused with ``last`` by the cell's policy (:mod:`cell.touch_policy`),
    each at its logged sensor pose."""
    poses = [_pose(m.json()["T_w_sh"]) for m in log.topic(topics.FRAMES)]
    first_frames = logged_frames(log, hole_from_last=2)
    if len(poses) < 2 or "hole" not in first_frames:
        raise LogError(f"{log.path}: a reversal estimate without the touch before it")
    truths = log.topic(topics.SIM_TRUTH)
    if len(truths) >= 2:  # SIMULATION GROUND TRUTH of the first touch, for the oracle
        empty = np.zeros((0, 0))
        T_true = _pose(truths[-2].json()["T_sp_sh_true"])
        first_frames["hole"].truth = SimTruth(empty, empty, empty, empty, T_true)
    first = est_plugin.estimate(frames["peg"], first_frames["hole"], frames.get("background"))
    state = TouchState(reversal_of=(poses[-2], first))
    step = next_step(last, poses[-1], recipe, half_view_mm(frames["hole"]), state)
    if step.action != "insert" or step.estimate is None:
        raise CellError(f"the replayed reversal was not inserted on: {step.note}")
    return step.estimate


def replay_log(
    path: str | Path,
    estimator: str | None = None,
    recipe_file: Path | None = None,
    cell_file: Path | None = None,
) -> ReplayResult:
    """Replay one log; see the module docstring."""
    log = read_log(path)
    recipe, cell = _recipe_and_cell(log, path, recipe_file, cell_file)
    frames = logged_frames(log)
    estimates = [m.json() for m in log.topic(topics.ESTIMATE)]
    outcome_msgs = log.topic(topics.OUTCOME)
    logged_outcome = outcome_msgs[-1].json()["outcome"] if outcome_msgs else "interrupted"
    truth_msgs = log.topic(topics.SIM_TRUTH)
    truth = truth_msgs[-1].json() if truth_msgs else None
    logged = estimates[-1] if estimates else None
    name = estimator or cell.estimator.plugin

    def not_replayed(outcome: str | None, why: str) -> ReplayResult:
        return ReplayResult(
            str(path), name, logged, None, False, logged_outcome, outcome, None, None, why
        )

    if "peg" not in frames or "hole" not in frames:
        return not_replayed(None, "the log has no peg and hole frames to replay")
    if truth is not None:  # SIMULATION GROUND TRUTH, so the oracle can be replayed too
        empty = np.zeros((0, 0))
        frames["peg"].truth = SimTruth(empty, empty, empty, empty, SE2())
        frames["hole"].truth = SimTruth(empty, empty, empty, empty, _pose(truth["T_sp_sh_true"]))
    params = cell.estimator.params if name == cell.estimator.plugin else {}
    seed = int(log.run().get("seed", "0") or 0)
    est_plugin = registry.load("estimator", name)(dict(params), PluginContext(recipe, seed, None))
    note = ""
    try:
        new = est_plugin.estimate(frames["peg"], frames["hole"], frames.get("background"))
        if logged is not None and "+reversal" in str(logged.get("method", "")):
            new = _replayed_reversal(log, recipe, est_plugin, frames, new)
    except Exception as exc:  # a failing estimator is a replay result, not a crash
        return not_replayed("failed", f"replayed estimate failed: {exc}")
    replayed = new.as_dict()
    identical = logged is not None and all(
        abs(logged["T_sp_sh"][k] - replayed["T_sp_sh"][k]) < 1e-9
        for k in ("x_mm", "y_mm", "theta_deg")
    )
    logged_err = replayed_err = None
    replayed_outcome = None
    if truth is not None:
        T_true = _pose(truth["T_sp_sh_true"])
        if logged is not None:
            logged_err = pose_error(_pose(logged["T_sp_sh"]), T_true, recipe.symmetry)
        replayed_err = pose_error(new.T_sp_sh, T_true, recipe.symmetry)
        replayed_outcome, note = _replayed_insertion(log, recipe, cell, new, truth, frames["hole"])
    return ReplayResult(
        str(path),
        name,
        logged,
        replayed,
        identical,
        logged_outcome,
        replayed_outcome,
        logged_err,
        replayed_err,
        note,
    )
