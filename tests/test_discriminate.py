"""Deciding between a placement and its forbidden turn by measuring where they disagree."""

from __future__ import annotations

import numpy as np
import shapely

from cell.geometry import SE2, polygon, transform_shape
from plugins.estimator import discriminate
from plugins.sensor.heightmap import pixel_grid_mm

MM_PER_PX = 18.88 / 320
SHAPE = (240, 320)
#: a square with two chamfered corners (USB Standard-B): no rotational symmetry
PLUG = polygon([(-4.0, -3.6), (4.0, -3.6), (4.0, 2.5), (2.9, 3.6), (-2.9, 3.6), (-4.0, 2.5)])


def _mask(shape, pose: SE2) -> np.ndarray:
    """Pixels (H, W) inside ``shape`` placed at ``pose`` in the sensor frame."""
    xy = pixel_grid_mm(*SHAPE, MM_PER_PX)
    placed = transform_shape(shape, pose)
    return shapely.contains_xy(placed, xy[:, 0], xy[:, 1]).reshape(SHAPE)


def _case(truth: SE2):
    peg_mask = _mask(PLUG, SE2())
    rows, cols = np.nonzero(peg_mask)
    peg_pts = np.column_stack([(cols - 159.5) * MM_PER_PX, (rows - 119.5) * MM_PER_PX])[::7]
    # the gel fills an opening's interior and falls short of its corners: a soft fill
    hole_fill = _mask(PLUG.buffer(-0.15), truth).astype(float) * 0.6
    turned = truth @ SE2(0.0, 0.0, 180.0)  # the same outline turned half way: the rival
    return peg_mask, hole_fill, peg_pts, turned


def test_the_true_placement_beats_its_forbidden_half_turn_either_way_round():
    truth = SE2(0.7, -0.4, 20.0)
    peg_mask, hole_fill, peg_pts, turned = _case(truth)
    right = discriminate.compare(
        peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, truth, turned, peg_pts, ramp_mm=0.15
    )
    assert right.decided and right.first_wins and right.evidence > 0.4
    wrong = discriminate.compare(
        peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, turned, truth, peg_pts, ramp_mm=0.15
    )
    assert wrong.decided and not wrong.first_wins
    decision = discriminate.tournament(
        turned,
        [truth],
        lambda a, b: discriminate.compare(peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, a, b, peg_pts),
    )
    assert decision.winner is truth and decision.undecided is None


def test_a_disagreement_out_of_view_is_undecided_and_says_where_to_look():
    truth = SE2(0.0, 5.6, 0.0)  # the chamfered corners run off the bottom of the view
    peg_mask, hole_fill, peg_pts, turned = _case(truth)
    verdict = discriminate.compare(
        peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, truth, turned, peg_pts
    )
    assert not verdict.decided
    assert verdict.where_mm is not None
    view = (-159.5 * MM_PER_PX, 159.5 * MM_PER_PX, -119.5 * MM_PER_PX, 119.5 * MM_PER_PX)
    centre = discriminate.retouch_centre(np.array([0.0, 5.6]), verdict.where_mm, view)
    # the re-touch brings the disagreement 2.5 mm inside the view
    assert abs(verdict.where_mm[1] - centre[1]) <= view[3] - 2.5 + 1e-9
    assert centre[1] > 0.0


def test_placements_that_agree_have_nothing_to_decide():
    pose = SE2(0.3, 0.2, 10.0)
    peg_mask, hole_fill, peg_pts, _ = _case(pose)
    verdict = discriminate.compare(peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, pose, pose, peg_pts)
    assert verdict.pixels == (0, 0) and not verdict.decided and verdict.where_mm is None


def test_a_rival_that_won_is_not_measured_against_its_own_copies():
    truth = SE2(0.7, -0.4, 20.0)
    peg_mask, hole_fill, peg_pts, turned = _case(truth)
    copy = SE2(truth.x_mm + 0.01, truth.y_mm, truth.theta_deg + 0.2)  # another start, converged
    measured = []

    def measure(a, b):
        measured.append((a, b))
        return discriminate.compare(peg_mask, MM_PER_PX, hole_fill, MM_PER_PX, a, b, peg_pts)

    def same(a, b):
        return abs(a.x_mm - b.x_mm) < 0.05 and abs(a.theta_deg - b.theta_deg) < 1.0

    decision = discriminate.tournament(turned, [truth, copy], measure, same=same)
    assert decision.winner is truth and decision.undecided is None
    assert len(measured) == 1  # the copy was passed over, not read as undecided
    unguarded = discriminate.tournament(turned, [truth, copy], measure)
    assert unguarded.undecided is copy  # what the cell did before: refused a decided pose


def test_the_outline_basin_is_where_the_part_lands_not_the_frames_origin():
    from cell.symmetry import Symmetry
    from plugins.estimator.touch2insert import in_basin

    anchor = np.array([3.5, 3.0])  # the part 4.6 mm off the sensor's centre
    start = SE2(0.0, 0.0, 0.0)
    ripple = SE2.from_matrix(  # turned 8° about the part: ICP's lattice ripple
        (SE2(*anchor, 0.0) @ SE2(0.0, 0.0, 8.0) @ SE2(*-anchor, 0.0)).as_matrix()
    )
    assert np.hypot(ripple.x_mm, ripple.y_mm) > 0.5  # the origin's image moved far
    assert in_basin(ripple, start, anchor, Symmetry(1))
    assert not in_basin(ripple, start, anchor, Symmetry(24))  # a quarter of 15° is 3.75°
    slid = SE2(0.6, 0.0, 0.0)
    assert not in_basin(slid, start, anchor, Symmetry(1))
    assert not in_basin(
        SE2.from_matrix((SE2(*anchor, 0.0) @ SE2(0.0, 0.0, 25.0) @ SE2(*-anchor, 0.0)).as_matrix()),
        start,
        anchor,
        Symmetry(1),
    )


def test_an_in_view_landing_is_midway_between_icp_and_the_outline_and_keeps_the_turn():
    from plugins.estimator.touch2insert import landed_midway

    anchor = np.array([2.0, -1.5])  # the peg cloud's centre, off the frame's origin
    icp, outline = SE2(0.3, 3.1, 40.0), SE2(0.5, 2.8, 40.6)
    mid = landed_midway(icp, outline, anchor)
    assert mid.theta_deg == icp.theta_deg  # the turn is the outline-turned winner's
    want = 0.5 * (icp.apply(anchor[None])[0] + outline.apply(anchor[None])[0])
    assert np.allclose(mid.apply(anchor[None])[0], want, atol=1e-12)
    assert np.allclose(landed_midway(icp, icp, anchor).as_matrix(), icp.as_matrix())


def test_a_turn_is_measurable_only_where_it_moves_enough_of_the_outline_for_pixels():
    from cell.geometry import circle, place, rectangle

    hexagon = polygon([(3.6 * np.cos(a), 3.6 * np.sin(a)) for a in np.radians(range(0, 360, 60))])
    latched = rectangle(11.7, 6.6).union(place(rectangle(3.2, 1.4), (0.0, -4.0), 0.0))
    keyed = circle(3.0).union(place(rectangle(1.0, 1.0), (0.0, 3.2), 0.0))
    mm_per_px = 0.0593
    # a 1/4-inch hex's corners turned 30° are too thin once its 0.3 mm lead-in is kept clear
    assert not discriminate.turn_measurable(hexagon, 30.0, mm_per_px, ramp_mm=0.15)
    assert discriminate.turn_measurable(hexagon, 30.0, mm_per_px)  # without one they are not
    assert discriminate.turn_measurable(latched, 180.0, mm_per_px)
    assert discriminate.turn_measurable(keyed, 90.0, mm_per_px, ramp_mm=0.15)
    assert not discriminate.turn_measurable(keyed, 90.0, 0.3)  # a coarser sensor cannot
