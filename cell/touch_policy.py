"""What the cell does after each estimate: insert, touch again, or refuse.

Pure functions of the estimate, the recipe and where the cycle stands in its touches
(:class:`TouchState`), shared by the cell (:mod:`cell.sequence`), the benchmarks
(:func:`bench.evaluation.retouched_errors`) and the log tools, so all three decide alike:

- a doubtful estimate (low confidence, ambiguous) or one whose opening ran out of the view is
  touched again (:func:`retouch_reason`), centred on the estimated hole or on what was seen of
  it, turned so a long opening lies along the view's long side (:func:`retouch_pose`), up to
  the recipe's ``retouch_retries``; nothing seen, the next touch follows a search pattern
  about the nominal hole (:func:`search_pose`);
- a trusted estimate of a part whose rotation rests on one small feature is confirmed by a
  touch turned 180° and the two are fused; two that disagree are touched again as a second
  pair a quarter turn round (:mod:`cell.reversal`);
- what is still doubtful when the retries are spent is refused; a cut one is inserted on
  only if its opening cannot fit a view (:func:`opening_fits_view`): one that could have been
  seen whole, yet was not, is a guess.

Frames: a touch's sensor frame ``sh`` and a frame ``c`` shared by all of a cycle's touches
(the world in the cell, the first touch's frame in a benchmark); mm, degrees.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from cell.contracts import Estimate, TactileFrame
from cell.geometry import SE2
from cell.recipe import ConnectorRecipe
from cell.reversal import (
    MAX_REVERSAL_PAIRS,
    arbitration_pose,
    disagreement,
    fuse_placements,
    reversal_pose,
)


def retouch_reason(est: Estimate, process, half_view: tuple[float, float]) -> tuple[str, bool]:
    """Why the cell should touch the hole again before inserting on ``est`` ("" if it need
    not), and whether it may insert on ``est`` once its re-touches are spent; ``half_view``
    (mm): half the extents of the view ``est`` was made from (:func:`half_view_mm`).

    A confidence below the recipe's ``min_confidence`` or an ambiguous estimate must not be
    inserted on. A confident estimate whose opening was cut by the edge of the view is
    re-touched centred on the estimated hole (the cut is where the estimate is weakest). If
    the opening is still cut when the retries are spent, it is inserted on only when the
    opening cannot fit a view (:func:`opening_fits_view`): one that fits, centred on where
    the estimate puts it, would have been seen whole had the estimate been right.
    """
    doubt = _doubt(est, process)
    if doubt:
        return doubt, False
    if est.opening_cut_by_view:
        if opening_fits_view(est, half_view):
            why = "hole opening cut by the edge of the view, though a view centred on it holds it"
            return why, False
        return "hole opening cut by the edge of the view, which cannot hold it whole", True
    return "", True


def opening_fits_view(est: Estimate, half_view: tuple[float, float]) -> bool:
    """Whether the opening's footprint where ``est`` puts it (the peg's cross-section), in
    a view of half extents ``half_view`` (mm) centred on it and turned as the re-touch turns
    (:func:`turn_to_fit_view`), keeps ``FIT_MARGIN_MM`` inside it. False without peg points."""
    centre = est.hole_centre_mm()
    if centre is None:
        return False
    footprint, turn = _footprint_and_turn(est, centre, half_view)
    return view_clearance_mm(footprint, turn, half_view) >= FIT_MARGIN_MM


def _doubt(est: Estimate, process) -> str:
    """Why ``est`` must not be inserted on whatever the view saw ("" if it is confident and
    not ambiguous): a confidence below the recipe's ``min_confidence``, or a rival as good."""
    if est.confidence < process.min_confidence:
        return f"confidence {est.confidence:.2f} below recipe minimum {process.min_confidence:.2f}"
    if not est.ambiguous:
        return ""
    turn = est.rival_turn_deg
    rival = ""
    if turn is not None and abs(turn) >= 5.0:
        rival = (
            f"; turned {abs(turn):.0f}°, which the part's symmetry does not allow, it fits as well"
        )
    elif turn is not None:
        rival = "; another placement of the part fits as well"
    return f"ambiguous (margin {est.margin:.2f}{rival})"


def _footprint_and_turn(
    est: Estimate, centre: np.ndarray, half_view: tuple[float, float]
) -> tuple[np.ndarray, float]:
    """The opening's footprint where ``est`` puts it (the peg's cross-section), relative to
    a touch centred on ``centre`` (N, 2; mm, the estimate's sensor frame), and the turn
    (degrees) that touch takes to fit it into the view (:func:`turn_to_fit_view`)."""
    footprint = est.placed_peg_points_mm() - centre
    return footprint, turn_to_fit_view(footprint, half_view)


def retouch_centre_mm(est: Estimate, process) -> np.ndarray | None:
    """Where the next touch centres the sensor, in the last hole-touch sensor frame (2,), mm:
    on the estimated hole when ``est`` is confident and not ambiguous (its opening ran out
    of the view, and the estimate places the whole opening), else on the centroid of what
    that touch saw of the hole (a hole cut by the view comes fully into it); an ambiguous
    estimate that names where the deciding difference lies (``retouch_at_mm``) is touched
    there. None if it saw nothing."""
    if est.ambiguous and est.retouch_at_mm is not None:
        return np.asarray(est.retouch_at_mm, float)
    centre = est.hole_centre_mm() if not _doubt(est, process) else None
    if centre is None and len(est.hole_points_mm):
        centre = est.hole_points_mm.mean(axis=0)
    return centre


#: mm the opening's estimated footprint should keep from the edge of the next touch's view:
#: the landing of an estimate cut by the view can be off by about a millimetre along the cut
#: (development poses), and the whole opening must come into the next view
FIT_MARGIN_MM = 1.0


def half_view_mm(frame: TactileFrame) -> tuple[float, float]:
    """Half the extent of ``frame``'s view along the sensor's x and y (pixel centres), mm."""
    h, w = frame.image.shape[:2]
    return (w - 1) / 2 * frame.mm_per_pixel, (h - 1) / 2 * frame.mm_per_pixel


def view_clearance_mm(
    points_mm: np.ndarray, turn_deg: float, half_view: tuple[float, float]
) -> float:
    """How far (mm) points (N, 2) of the sensor frame, seen from a sensor turned by ``turn_deg``
    about the frame's origin, stay inside a view of half extents ``half_view``; negative
    when they reach outside it."""
    q = SE2(0.0, 0.0, turn_deg).inverse().apply(points_mm)
    return float(min(half_view[0] - np.abs(q[:, 0]).max(), half_view[1] - np.abs(q[:, 1]).max()))


def turn_to_fit_view(points_mm: np.ndarray, half_view: tuple[float, float]) -> float:
    """The turn (degrees, about the sensor's axis) of a touch centred on the origin that best
    fits ``points_mm`` (N, 2; a footprint in that touch's unturned frame) into a view of half
    extents ``half_view``: 0 when the footprint keeps ``FIT_MARGIN_MM`` unturned, else the
    turn among 0 and the footprint's principal axis laid along either side of the view that
    leaves it the most room (a long opening laid along the view's long side)."""
    if len(points_mm) < 2 or view_clearance_mm(points_mm, 0.0, half_view) >= FIT_MARGIN_MM:
        return 0.0
    rel = points_mm - points_mm.mean(axis=0)
    _, vectors = np.linalg.eigh(rel.T @ rel)
    axis = math.degrees(math.atan2(vectors[1, 1], vectors[0, 1]))  # the principal axis
    long_x = half_view[0] >= half_view[1]
    lay = axis if long_x else axis - 90.0  # the principal axis along the view's long side
    candidates = [0.0] + [((lay + k * 90.0 + 90.0) % 180.0) - 90.0 for k in (0, 1)]
    return max(candidates, key=lambda turn: view_clearance_mm(points_mm, turn, half_view))


def retouch_pose(est: Estimate, process, half_view: tuple[float, float]) -> SE2 | None:
    """Where and how turned the next touch presses, in the last hole-touch sensor frame:
    centred as :func:`retouch_centre_mm` says and turned as :func:`turn_to_fit_view` says
    for the opening's estimated footprint (the peg's cross-section where ``est`` puts it),
    so a long opening the view cut is seen whole. None if the last touch saw nothing."""
    centre = retouch_centre_mm(est, process)
    if centre is None:
        return None
    turn = 0.0
    if len(est.peg_points_mm):
        _, turn = _footprint_and_turn(est, centre, half_view)
    return SE2(float(centre[0]), float(centre[1]), turn)


def search_pose(retouch: int, process) -> SE2:
    """Where re-touch ``retouch`` (1, 2, ...) presses when nothing of the hole was seen, in
    the nominal hole's frame: ``retouch_offset_mm`` from it in a square pattern."""
    ang = math.radians(90.0 * (retouch - 1))
    step = process.retouch_offset_mm
    return SE2(step * math.cos(ang), step * math.sin(ang))


@dataclass(frozen=True)
class TouchState:
    """Where a cycle stands in its touches of the hole."""

    #: re-touches of a doubtful or cut estimate so far (the reversal touches are not ones)
    retouches: int = 0
    #: a reversal under way: the first touch's sensor pose in the shared frame ``c`` and its
    #: trusted estimate
    reversal_of: tuple[SE2, Estimate] | None = None
    #: reversal pairs begun (at most ``MAX_REVERSAL_PAIRS``)
    reversal_pairs: int = 0
    #: a reversal pair's two touches disagreed: only a second pair's mean may be inserted on
    disagreed: bool = False

    @property
    def reversal_tried(self) -> bool:
        """Whether a reversal pair is finished (fused, refused, or its touch was doubtful)."""
        return self.reversal_pairs > 0 and self.reversal_of is None


@dataclass(frozen=True)
class NextStep:
    """What follows an estimate. ``action``: ``insert`` (on ``estimate``: the estimate
    itself, or the reversal's fused one), ``retouch`` (a doubtful or cut estimate), ``reverse``
    (the reversal touch) or ``refuse``. ``touch_at``: where the next touch presses, in the last
    touch's sensor frame (None: nothing of the hole was seen; :func:`search_pose`). ``note``:
    what the cell logs ("" for a plain insert), at ``level``."""

    action: str
    note: str
    state: TouchState
    estimate: Estimate | None = None
    touch_at: SE2 | None = None
    level: str = "warning"


def next_step(
    est: Estimate,
    T_c_sh: SE2,
    recipe: ConnectorRecipe,
    half_view: tuple[float, float],
    state: TouchState,
) -> NextStep:
    """The step after ``est``, made from the touch whose sensor frame lies at ``T_c_sh`` in
    the cycle's shared frame, with the view of half extents ``half_view`` (mm)."""
    process = recipe.process
    why, may_insert = retouch_reason(est, process, half_view)
    if not why:
        return _confirmed(est, T_c_sh, recipe, state)
    if state.reversal_of is not None:
        return _first_of_a_doubtful_reversal(why, T_c_sh, state)
    if state.retouches < process.retouch_retries:
        n = state.retouches + 1
        at = retouch_pose(est, process, half_view)
        if at is not None and recipe.reversal_touch:
            # the same way round the sensor would repeat its own error on the small feature
            at = SE2(at.x_mm, at.y_mm, at.theta_deg + 180.0)
        return NextStep(
            "retouch", f"{why}; re-touch {n}", dataclasses.replace(state, retouches=n), touch_at=at
        )
    if may_insert and not state.disagreed:
        note = f"{why} after {state.retouches} re-touches; inserting"
        return NextStep("insert", note, state, est)
    return NextStep("refuse", f"{why} after {state.retouches} re-touches", state)


def _first_of_a_doubtful_reversal(why: str, T_c_sh: SE2, state: TouchState) -> NextStep:
    """The reversal touch came out doubtful: it adds nothing, so the first touch's trusted
    estimate is inserted on (expressed in the last touch's sensor frame), unless an earlier
    pair disagreed: then that one touch would outvote one of two with nothing to confirm it."""
    T_c_first, first = state.reversal_of
    state = dataclasses.replace(state, reversal_of=None)
    if state.disagreed:
        note = f"the second reversal pair's turned touch is doubtful ({why}); the first disagreed"
        return NextStep("refuse", note, state)
    first_to_last = T_c_sh.inverse() @ T_c_first  # the first touch's frame in the last's
    again = dataclasses.replace(
        first,
        T_sp_sh=first_to_last @ first.T_sp_sh,
        hole_points_mm=first_to_last.apply(first.hole_points_mm)
        if len(first.hole_points_mm)
        else first.hole_points_mm,
        hole_height_mm=None,  # an image of the first touch: it does not lie on the last's
        method=f"{first.method}+reversal-doubtful",
    )
    note = f"reversal touch doubtful ({why}); inserting on the first touch's estimate"
    return NextStep("insert", note, state, again)


def _confirmed(est: Estimate, T_c_sh: SE2, recipe: ConnectorRecipe, state: TouchState) -> NextStep:
    """A trusted estimate: inserted on, or confirmed first by a reversal pair."""
    if state.reversal_of is not None:
        return _reversal_pair(est, T_c_sh, recipe, state)
    if not recipe.reversal_touch or (state.reversal_pairs and not state.disagreed):
        return NextStep("insert", "", state, est)
    centre = retouch_centre_mm(est, recipe.process)
    if centre is None or state.reversal_pairs >= MAX_REVERSAL_PAIRS:
        if state.disagreed:  # never an unconfirmed touch after a pair that disagreed
            return NextStep(
                "refuse", "a reversal pair disagreed and no other can be touched", state
            )
        return NextStep("insert", "", state, est)
    note = (
        "confident; reversal touch (sensor turned 180°): the part's rotation rests on one "
        "small feature"
    )
    later = dataclasses.replace(
        state, reversal_of=(T_c_sh, est), reversal_pairs=state.reversal_pairs + 1
    )
    return NextStep("reverse", note, later, touch_at=reversal_pose(centre), level="info")


def _reversal_pair(
    est: Estimate, T_c_sh: SE2, recipe: ConnectorRecipe, state: TouchState
) -> NextStep:
    """The trusted turned touch of a reversal pair: fused with the pair's first and inserted
    on if the two agree; if not, a second pair a quarter turn round, or a refusal."""
    T_c_first, first = state.reversal_of
    state = dataclasses.replace(state, reversal_of=None)
    peg_centre = est.peg_points_mm.mean(axis=0) if len(est.peg_points_mm) else np.zeros(2)
    fused, apart_mm, apart_deg = fuse_placements(
        T_c_first @ first.T_sp_sh, T_c_sh @ est.T_sp_sh, peg_centre, recipe.symmetry
    )
    why = disagreement(apart_mm, apart_deg)
    if why and state.reversal_pairs >= MAX_REVERSAL_PAIRS:
        return NextStep(
            "refuse", f"{why} (the second reversal pair; the first disagreed too)", state
        )
    if why:
        centre = retouch_centre_mm(est, recipe.process)
        if centre is None:
            return NextStep("refuse", why, state)
        state = dataclasses.replace(state, disagreed=True)
        note = f"{why}; touching again as a second pair, a quarter turn round"
        return NextStep("reverse", note, state, touch_at=arbitration_pose(centre))
    mean = dataclasses.replace(
        est, T_sp_sh=T_c_sh.inverse() @ fused, method=f"{est.method}+reversal"
    )
    note = (
        f"reversal touch agrees within {apart_mm:.2f} mm and {apart_deg:.2f}°; inserting on "
        "the mean of the two"
    )
    return NextStep("insert", note, state, mean, level="info")


def max_hole_touches(process) -> int:
    """The most hole touches :func:`next_step` lets a cycle make: the first, the recipe's
    ``retouch_retries`` and both touches of every reversal pair after the first's own."""
    return 1 + process.retouch_retries + 1 + 2 * (MAX_REVERSAL_PAIRS - 1)
