"""Schemas of the run log's channels.

Pictures, clouds, transforms and text use Foxglove's well-known protobuf schemas
(``foxglove.RawImage``, ``foxglove.PointCloud``, ``foxglove.FrameTransform``, ``foxglove.Log``)
so the file opens in the Foxglove app with images and 3-D panels. The cell's own records
(state transitions, estimate, wrench, outcome) are JSON with a JSON Schema, which Foxglove
plots and shows as raw messages.
"""

from __future__ import annotations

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
        "method": {"type": "string"},
        "elapsed_s": {"type": "number"},
        "oracle": {"type": "boolean"},
    },
}

WRENCH_SCHEMA = {
    "title": "touch2insert.Wrench",
    "type": "object",
    "description": "wrist wrench in the end-effector frame: N and N·mm",
    "properties": {k: {"type": "number"} for k in ("stamp_s", "fx", "fy", "fz", "tx", "ty", "tz")},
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

#: topic → (schema name or JSON schema dict)
TOPICS = {
    "/cell/state": STATE_SCHEMA,
    "/cell/estimate": ESTIMATE_SCHEMA,
    "/cell/outcome": OUTCOME_SCHEMA,
    "/robot/wrench": WRENCH_SCHEMA,
    "/cell/log": "foxglove.Log",
    "/tactile/peg": "foxglove.RawImage",
    "/tactile/hole": "foxglove.RawImage",
    "/tactile/background": "foxglove.RawImage",
    "/estimate/peg_points": "foxglove.PointCloud",
    "/estimate/hole_points": "foxglove.PointCloud",
    "/tf": "foxglove.FrameTransform",
}
