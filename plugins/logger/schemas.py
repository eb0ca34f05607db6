"""Schemas of the run log's channels.

Pictures, clouds, transforms and text use Foxglove's well-known protobuf schemas
(``foxglove.CompressedImage`` PNG, ``foxglove.PointCloud``, ``foxglove.FrameTransform``,
``foxglove.Log``)
so the file opens in the Foxglove app with images and 3-D panels. The cell's own records
(state transitions, estimate, wrench, outcome) are JSON with a JSON Schema, which Foxglove
plots and shows as raw messages.
"""

from __future__ import annotations

from cell.logs import topics

STATE_SCHEMA = {
    "title": "touch2insert.StateTransition",
    "type": "object",
    "properties": {
        "stamp_s": {"type": "number", "description": "cycle time, s"},
        "source": {"type": "string"},
        "dest": {"type": "string"},
        "trigger": {"type": "string"},
    },
    "required": ["stamp_s", "source", "dest", "trigger"],
}

POSE_PROPS = {
    "x_mm": {"type": "number"},
    "y_mm": {"type": "number"},
    "theta_deg": {"type": "number"},
}

ESTIMATE_SCHEMA = {
    "title": "touch2insert.Estimate",
    "type": "object",
    "properties": {
        "T_sp_sh": {"type": "object", "properties": POSE_PROPS},
        "confidence": {"type": "number"},
        "inlier_ratio": {"type": "number"},
        "margin": {"type": "number"},
        "ambiguous": {"type": "boolean"},
        "opening_cut_by_view": {
            "type": "boolean",
            "description": "the hole cross-section reaches the edge of the view",
        },
        "rival_turn_deg": {
            "type": ["number", "null"],
            "description": "turn (deg) to the best rival the part's symmetry does not allow",
        },
        "evidence": {
            "type": ["number", "null"],
            "description": "measurement between estimate and rival where they disagree, [-1, 1]",
        },
        "pipeline_shift_mm": {
            "type": ["number", "null"],
            "description": "the estimator's own displacement found by rendering the estimate's "
            "touch and estimating it again, taken off the pose, mm",
        },
        "method": {"type": "string"},
        "elapsed_s": {"type": "number"},
        "oracle": {"type": "boolean"},
    },
}

WRENCH_SCHEMA = {
    "title": "touch2insert.Wrench",
    "type": "object",
    "description": "wrist wrench in the end-effector frame: N and N·mm; during the insertion "
    "the peg tip's measured and commanded depth below the hole face, mm",
    "properties": {
        **{k: {"type": "number"} for k in ("stamp_s", "fx", "fy", "fz", "tx", "ty", "tz")},
        "depth_mm": {"type": ["number", "null"], "description": "measured depth, mm"},
        "depth_cmd_mm": {"type": ["number", "null"], "description": "commanded depth, mm"},
    },
}

OUTCOME_SCHEMA = {
    "title": "touch2insert.Outcome",
    "type": "object",
    "properties": {
        "outcome": {"type": "string", "enum": ["success", "failed", "aborted"]},
        "cause": {"type": "string"},
        "final_state": {"type": "string"},
    },
}

FRAMES_SCHEMA = {
    "title": "touch2insert.CycleFrames",
    "type": "object",
    "description": "measured frames of the cycle (mm, degrees): sensor at the hole touch, "
    "peg in the sensor at the peg touch, end effector in the peg frame",
    "properties": {
        k: {"type": "object", "properties": POSE_PROPS} for k in ("T_w_sh", "T_sp_p", "T_p_ee")
    },
}

SIM_TRUTH_SCHEMA = {
    "title": "touch2insert.SimTruth",
    "type": "object",
    "description": "SIMULATION GROUND TRUTH (never available on a real cell)",
    "properties": {
        k: {"type": "object", "properties": POSE_PROPS}
        for k in ("T_w_hole", "T_ee_p", "T_sp_sh_true")
    },
}

TACTILE_INFO_SCHEMA = {
    "title": "touch2insert.TactileInfo",
    "type": "object",
    "description": "scale and kind of the tactile image logged at the same time",
    "properties": {
        "kind": {"type": "string"},
        "mm_per_pixel": {"type": "number"},
        "stamp_s": {"type": "number"},
    },
}

SAFE_SCHEMA = {
    "title": "touch2insert.SafeStop",
    "type": "object",
    "description": "how the cycle reached the safe state: the failure's kind and source, and "
    "the time from detection (or the e-stop request) to the robot's stop, on each clock",
    "properties": {
        "kind": {"type": "string"},
        "state": {"type": "string"},
        "source": {"type": "string"},
        "detail": {"type": "string"},
        "stop_latency_wall_ms": {"type": "number"},
        "stop_latency_sim_ms": {"type": "number"},
        "control_period_ms": {"type": "number"},
        "forced": {"type": "boolean"},
    },
}

#: topic → (schema name or JSON schema dict)
TOPICS = {
    topics.STATE: STATE_SCHEMA,
    topics.ESTIMATE: ESTIMATE_SCHEMA,
    topics.OUTCOME: OUTCOME_SCHEMA,
    topics.WRENCH: WRENCH_SCHEMA,
    topics.FRAMES: FRAMES_SCHEMA,
    topics.SIM_TRUTH: SIM_TRUTH_SCHEMA,
    topics.SAFE: SAFE_SCHEMA,
    topics.TACTILE_INFO: TACTILE_INFO_SCHEMA,
    topics.LOG: "foxglove.Log",
    topics.TACTILE_PEG: "foxglove.CompressedImage",  # PNG (lossless); older logs: RawImage
    topics.TACTILE_HOLE: "foxglove.CompressedImage",
    topics.TACTILE_BACKGROUND: "foxglove.CompressedImage",
    topics.PEG_POINTS: "foxglove.PointCloud",
    topics.HOLE_POINTS: "foxglove.PointCloud",
    "/tf": "foxglove.FrameTransform",
}
