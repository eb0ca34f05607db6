"""Quasi-static contact model of a compliant peg-in-hole insertion.

The peg (recipe ``peg.outline``) arrives over the hole (``hole.opening`` with its lead-in
chamfer) with a planar pose error ``T_h_p`` (what the estimate got wrong plus the robot's
repeatability) and is pushed down by a stiffness controller. Phases:

1. **Capture.** The peg outline must lie within the opening grown by the chamfer width (plus
   the peg's own tip chamfer); otherwise its tip lands on the flat face: *missed the chamfer*.
2. **Chamfer guidance.** The chamfer must move the peg laterally by δ (mm) to where it fits and
   turn it by Δφ = |φ| − φ_fit (deg), against the controller's lateral stiffness ``k_xy`` and
   rotational stiffness ``k_θ``: lateral force ``F = k_xy·δ + k_θ·Δφ / r`` with ``r`` the peg's
   half length (the lever of its corner contacts). A chamfer surface at angle α to the axis
   with friction μ passes that on only while ``tan α < 1/μ`` (else *wedged on the chamfer*),
   and needs the axial force ``F_z = F·(tan α + μ)/(1 − μ·tan α)`` (force balance of normal and
   friction forces on the chamfer). ``F_z`` above the force limit: *force limit on the
   chamfer*; a rotation beyond tolerance that the chamfer cannot turn within the limit is
   reported as *jammed* (the corners lock in the slot).
3. **Entry (Whitney 1982).** The lateral tip force tilts the peg about its compliance centre
   ``L_c`` above the tip: θ₀ = F·L_c / k_tilt. With clearance ratio ``c = (D − d)/D`` across the
   narrow side, two-point contact starts at depth ``l₂ = (D − d)/θ₀``; *wedging* when
   ``l₂ < μ·D`` (θ₀ > c/μ). Past ``l₂`` the walls must straighten the peg: the wall couple
   ``N = k_tilt·(θ₀ − (D − d)/l)/l`` costs friction ``2μN`` axially; above the limit: *jammed*.
4. **Mating.** The connector's detent force (``insertion_force_n``) in the last millimetre.

Success: the insertion depth is reached with every axial force at or below the force limit.
Tolerances come from the recipe's real clearance and chamfer. Parameter sources: stiffnesses
are the recipe's controller settings; μ ≈ 0.3 (dry metal/plastic); ``k_tilt`` and ``L_c`` are
cell parameters (grip stiffness, grip height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cell.geometry import SE2
from cell.recipe import ConnectorRecipe


@dataclass(frozen=True)
class ContactParams:
    """Physical parameters of the cell's insertion (mm, N, degrees)."""

    friction: float = 0.3
    tilt_stiffness_nmm_per_rad: float = 5000.0
    compliance_center_mm: float = 15.0
    depth_step_mm: float = 0.1
    #: axial resistance (N) of something in the hole past the lead-in (a simulated fault)
    obstruction_n: float = 0.0


@dataclass
class ContactOutcome:
    """Result of one simulated insertion; forces in N, depths in mm."""

    success: bool
    cause: str
    depth_reached_mm: float
    max_force_n: float
    profile: list[tuple[float, float, float]] = field(default_factory=list)  # depth, Fz, Flat
    detail: dict[str, float] = field(default_factory=dict)


def _vertices(shape: BaseGeometry) -> np.ndarray:
    return np.asarray(shape.exterior.coords)[:-1]


def max_excursion(points: np.ndarray, region: BaseGeometry) -> float:
    """Largest distance (mm) by which any point lies outside ``region`` (≤ 0: all inside)."""
    pts = shapely.points(points[:, 0], points[:, 1])
    inside = shapely.contains_xy(region, points[:, 0], points[:, 1])
    dist = shapely.distance(region.exterior, pts)
    return float(np.max(np.where(inside, -dist, dist)))


def rotation_tolerance_deg(recipe: ConnectorRecipe) -> float:
    """Largest in-plane rotation (deg) at which the centred peg still fits the opening."""
    if recipe.symmetry_deg == 360:
        return 180.0
    peg, opening = _vertices(recipe.peg.outline_polygon()), recipe.hole.opening_polygon()
    lo, hi = 0.0, 45.0
    for _ in range(30):
        mid = (lo + hi) / 2
        if max_excursion(SE2(0, 0, mid).apply(peg), opening) <= 0:
            lo = mid
        else:
            hi = mid
    return lo


def lateral_correction(peg_vertices: np.ndarray, opening: BaseGeometry, iterations: int = 60):
    """Smallest-ish translation (mm, (2,)) that brings the peg vertices inside the opening."""
    shift = np.zeros(2)
    for _ in range(iterations):
        pts = peg_vertices + shift
        ex = max_excursion(pts, opening)
        if ex <= 0:
            return shift
        worst = pts[
            np.argmax(
                shapely.distance(opening.exterior, shapely.points(pts[:, 0], pts[:, 1]))
                * ~shapely.contains_xy(opening, pts[:, 0], pts[:, 1])
            )
        ]
        nearest = shapely.ops.nearest_points(opening.exterior, shapely.Point(worst))[0]
        direction = np.array([nearest.x - worst[0], nearest.y - worst[1]])
        shift += direction / (np.linalg.norm(direction) + 1e-12) * (ex + 1e-4)
    return shift


def narrow_clearance(recipe: ConnectorRecipe) -> tuple[float, float]:
    """(D, d): hole and peg widths (mm) across their narrow side."""

    def narrow(shape: BaseGeometry) -> float:
        rect = shape.minimum_rotated_rectangle
        xy = np.asarray(rect.exterior.coords)
        sides = np.hypot(*np.diff(xy[:3], axis=0).T)
        return float(min(sides))

    return narrow(recipe.hole.opening_polygon()), narrow(recipe.peg.outline_polygon())


def simulate_insertion(
    recipe: ConnectorRecipe, T_h_p: SE2, params: ContactParams = ContactParams()
) -> ContactOutcome:
    """Push the peg, placed at ``T_h_p`` over the hole, to the recipe's insertion depth."""
    import shapely.ops  # noqa: F401  (nearest_points)

    proc, hole = recipe.process, recipe.hole
    mu, limit = params.friction, proc.force_limit_n
    peg_local = _vertices(recipe.peg.outline_polygon())
    opening = hole.opening_polygon()
    phi = T_h_p.theta_deg
    if recipe.symmetry_deg == 180:
        phi = (phi + 90.0) % 180.0 - 90.0
    elif recipe.symmetry_deg == 360:
        phi = 0.0
    placed = SE2(T_h_p.x_mm, T_h_p.y_mm, phi).apply(peg_local)
    capture = opening.buffer(hole.chamfer_mm + recipe.peg.tip_chamfer_mm)
    outside = max_excursion(placed, capture)
    detail = {
        "offset_mm": math.hypot(T_h_p.x_mm, T_h_p.y_mm),
        "rotation_deg": phi,
        "capture_excess_mm": outside,
    }
    if outside > 0:
        return ContactOutcome(
            False,
            f"missed the chamfer: the tip lands {outside:.2f} mm "
            "outside the lead-in, on the housing face",
            0.0,
            proc.insertion_force_n,
            [(0.0, proc.insertion_force_n, 0.0)],
            detail,
        )

    phi_fit = rotation_tolerance_deg(recipe)
    turn = max(0.0, abs(phi) - phi_fit)
    phi_after = math.copysign(min(abs(phi), phi_fit), phi)
    turned = SE2(T_h_p.x_mm, T_h_p.y_mm, phi_after).apply(peg_local)
    delta = float(np.linalg.norm(lateral_correction(turned, opening)))
    lever = max(float(np.max(np.hypot(*peg_local.T))), 1e-3)
    f_lat = (
        proc.lateral_stiffness_n_per_mm * delta
        + proc.rotational_stiffness_nmm_per_deg * turn / lever
    )
    tan_a = math.tan(math.radians(hole.chamfer_angle_deg))
    detail.update(
        lateral_correction_mm=delta,
        rotation_correction_deg=turn,
        rotation_tolerance_deg=phi_fit,
        lateral_force_n=f_lat,
    )
    chamfer_depth = hole.chamfer_mm / tan_a
    profile: list[tuple[float, float, float]] = []
    if f_lat > 0 and mu * tan_a >= 1.0:
        return ContactOutcome(
            False,
            f"wedged on the chamfer: friction {mu} locks a {hole.chamfer_angle_deg:.0f}° lead-in",
            0.0,
            0.0,
            profile,
            detail,
        )
    f_chamfer = f_lat * (tan_a + mu) / (1.0 - mu * tan_a) if f_lat > 0 else 0.0
    steps = max(2, int(math.ceil(chamfer_depth / params.depth_step_mm)))
    for i in range(1, steps + 1):
        profile.append((chamfer_depth * i / steps, f_chamfer * i / steps, f_lat * i / steps))
    if f_chamfer > limit:
        cause = (
            f"jammed in the lead-in: turning the peg {turn:.2f}° beyond its "
            f"{phi_fit:.2f}° tolerance needs Fz {f_chamfer:.1f} N > limit {limit:.1f} N"
            if turn > 0 and proc.rotational_stiffness_nmm_per_deg * turn / lever > 0.5 * f_lat
            else f"force limit on the chamfer: centring {delta:.2f} mm needs Fz "
            f"{f_chamfer:.1f} N > limit {limit:.1f} N"
        )
        return ContactOutcome(False, cause, 0.0, f_chamfer, profile, detail)

    big_d, small_d = narrow_clearance(recipe)
    gap = max(big_d - small_d, 1e-6)
    tilt = f_lat * params.compliance_center_mm / params.tilt_stiffness_nmm_per_rad
    two_point = gap / tilt if tilt > 0 else math.inf
    detail.update(tilt_rad=tilt, two_point_depth_mm=two_point, clearance_ratio=gap / big_d)
    if two_point < mu * big_d:
        return ContactOutcome(
            False,
            f"wedged at {two_point:.2f} mm: tilt {math.degrees(tilt):.2f}° "
            f"exceeds c/μ ({math.degrees(gap / big_d / mu):.2f}°)",
            two_point,
            f_chamfer,
            profile,
            detail,
        )
    depth = 0.0
    max_force = f_chamfer
    while depth < proc.insertion_depth_mm - 1e-9:
        depth = min(depth + params.depth_step_mm, proc.insertion_depth_mm)
        f_z = params.obstruction_n
        if depth > two_point:
            wall = params.tilt_stiffness_nmm_per_rad * max(0.0, tilt - gap / depth) / depth
            f_z += 2 * mu * wall
        if depth > proc.insertion_depth_mm - 1.0:
            f_z += proc.insertion_force_n
        max_force = max(max_force, f_z)
        profile.append((chamfer_depth + depth, f_z, 0.0))
        if f_z > limit:
            what = (
                f"jammed at {depth:.2f} mm depth"
                if f_z > proc.insertion_force_n + 1e-9
                else f"force limit at {depth:.2f} mm depth, in the connector's detents"
            )
            return ContactOutcome(
                False,
                f"{what}: Fz {f_z:.1f} N > limit {limit:.1f} N",
                depth,
                f_z,
                profile,
                detail,
            )
    return ContactOutcome(True, "inserted", depth, max_force, profile, detail)
