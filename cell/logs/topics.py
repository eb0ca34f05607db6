"""The run log's topics, defined once: the MCAP logger plugin writes them and every reader
(audit, replay, report, index, fault matrix) and the Foxglove layout name them from here."""

from __future__ import annotations

STATE = "/cell/state"  # every state entered (JSON: source, dest, trigger, t)
ESTIMATE = "/cell/estimate"  # each estimate: pose, confidence, refusal, re-touch reason
OUTCOME = "/cell/outcome"  # the cycle's end: success or failed, the cause, the failed state
SAFE = "/cell/safe"  # the safe state's record: failure kind, stop latency, control period
FRAMES = "/cell/frames"  # the cell's frames at the touch (T_w_ee at each press)
LOG = "/cell/log"  # human-readable lines (foxglove.Log)
WRENCH = "/robot/wrench"  # wrist wrench samples with depth (N, N·mm, mm)
SIM_TRUTH = "/sim/truth"  # SIMULATION TRUTH: the true poses (simulated cells only)
TACTILE_INFO = "/tactile/info"  # per frame: kind, mm per pixel, stamp
TACTILE_PEG = "/tactile/peg"  # the peg touch (foxglove.CompressedImage, PNG; older: RawImage)
TACTILE_HOLE = "/tactile/hole"  # the hole touch
TACTILE_BACKGROUND = "/tactile/background"  # no-contact frames
PEG_POINTS = "/estimate/peg_points"  # the registered peg cloud (foxglove.PointCloud)
HOLE_POINTS = "/estimate/hole_points"  # the hole cloud

#: the image topic of each frame kind
TACTILE = {"peg": TACTILE_PEG, "hole": TACTILE_HOLE, "background": TACTILE_BACKGROUND}
