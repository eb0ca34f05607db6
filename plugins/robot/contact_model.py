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
4. **Features.** A hole feature (a boss: the USB-C tongue, a coaxial centre pin, a coding key
   set back in the opening) stops the peg at its depth unless the peg's recess there is
   aligned and deep enough; the outline alone cannot turn a peg whose outline is round.
5. **Mating.** Wall friction along the stroke and the connector's detents
   (``insertion_force_n``, a bump over the last millimetre).

The part's rotational symmetry is the drawing's (:attr:`ConnectorRecipe.symmetry`), never a
declared value. The controller stops where the axial force reaches the recipe's force limit:
a stall's profile ends at the limit (the logged force never exceeds what the controller
allows) and the cause gives the force the stage would have needed. Success: the insertion
depth is reached with every axial force below the force limit.
Tolerances come from the recipe's real clearance and chamfer. Parameter sources: stiffnesses
are the recipe's controller settings; μ ≈ 0.3 (dry metal/plastic); ``k_tilt`` and ``L_c`` are
cell parameters (grip stiffness, grip height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
import shapely.ops
from shapely.geometry.base import BaseGeometry

from cell.geometry import SE2, boundary_vertices, transform_shape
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
    #: axial stiffness (N/mm) of a rigid stop met by the tip: how far the controller's
    #: setpoint runs on before the force reaches its limit
    stall_stiffness_n_per_mm: float = 200.0


@dataclass
class ContactOutcome:
    """Result of one simulated insertion; forces in N, depths in mm.

    ``profile`` holds (stroke depth from the housing face, Fz, lateral force) samples;
    ``depth_reached_mm`` is the depth past the lead-in; ``stop_depth_mm`` the stroke depth
    where the tip stopped (on the face: 0). ``stage`` names what ended the stroke:
    ``inserted``, ``face``, ``lead_in``, ``wedged``, ``feature``, ``walls`` or ``detents``.
    """

    success: bool
    cause: str
    depth_reached_mm: float
    max_force_n: float
    profile: list[tuple[float, float, float]] = field(default_factory=list)  # depth, Fz, Flat
    detail: dict[str, float] = field(default_factory=dict)
    stop_depth_mm: float = 0.0
    stage: str = "inserted"
    #: the stroke ended because the axial force reached the force limit
    at_force_limit: bool = False


def _vertices(shape: BaseGeometry) -> np.ndarray:
    return boundary_vertices(shape)


def max_excursion(points: np.ndarray, region: BaseGeometry) -> float:
    """Largest distance (mm) by which any point lies outside ``region`` (≤ 0: all inside)."""
    pts = shapely.points(points[:, 0], points[:, 1])
    inside = shapely.contains_xy(region, points[:, 0], points[:, 1])
    dist = shapely.distance(region.boundary, pts)
    return float(np.max(np.where(inside, -dist, dist)))


def symmetric_turn_deg(recipe: ConnectorRecipe, theta_deg: float) -> float:
    """The peg's turn from the hole (deg) taken to the nearest turn the part's symmetry
    allows: in (−period/2, period/2]; 0 for a round part."""
    sym = recipe.symmetry
    if sym.round:
        return 0.0
    period = sym.period_deg
    turned = (theta_deg + period / 2.0) % period - period / 2.0
    return period / 2.0 if turned == -period / 2.0 else turned


def feature_collision(recipe: ConnectorRecipe, T_h_p: SE2) -> tuple[str, float] | None:
    """The first hole feature the peg placed at ``T_h_p`` strikes on its way down: (name,
    depth past the lead-in where it strikes, mm), or None.

    A hole boss whose top is ``b`` below the face stops solid peg material at depth ``b``;
    over a peg recess of depth ``r`` the peg clears it until ``b + r``. Overlaps thinner than
    5 µm are grazing contacts, not stops."""
    if not recipe.hole.features:
        return None
    outline = transform_shape(recipe.peg.outline_polygon(), T_h_p)
    recesses = [(transform_shape(f.to_polygon(), T_h_p), f.depth_mm) for f in recipe.peg.features]
    hits: list[tuple[float, str]] = []
    for boss in (f for f in recipe.hole.features if f.kind == "boss"):
        region = boss.to_polygon().buffer(-0.005)
        if region.is_empty:
            continue
        solid = outline.intersection(region)
        for recess, depth in recesses:
            if solid.is_empty:
                break
            over = solid.intersection(recess)
            if not over.is_empty and over.area > 1e-6:
                hits.append((boss.depth_mm + depth, boss.name))
            solid = solid.difference(recess)
        if not solid.is_empty and solid.area > 1e-6:
            hits.append((boss.depth_mm, boss.name))
    if not hits:
        return None
    depth, name = min(hits)
    return name, depth


#: rotation tolerances by recipe content hash: a property of the drawing, computed once (a
#: bisection of shapely tests, ~40 ms: too slow for a device simulator's thread per cycle)
_TOLERANCES: dict[str, float] = {}


def rotation_tolerance_deg(recipe: ConnectorRecipe) -> float:
    """Largest in-plane turn (deg) at which the centred peg still fits the opening (outline
    and hole features both); computed once per recipe."""
    key = recipe.content_hash()
    if key not in _TOLERANCES:
        _TOLERANCES[key] = _rotation_tolerance(recipe)
    return _TOLERANCES[key]


def _rotation_tolerance(recipe: ConnectorRecipe) -> float:
    peg, opening = _vertices(recipe.peg.outline_polygon()), recipe.hole.opening_polygon()
    deepest = recipe.process.insertion_depth_mm

    def fits(angle: float) -> bool:
        if max_excursion(SE2(0, 0, angle).apply(peg), opening) > 0:
            return False
        hit = feature_collision(recipe, SE2(0, 0, angle))
        return hit is None or hit[1] >= deepest

    if recipe.symmetry.round and fits(90.0) and fits(45.0):
        return 180.0
    hi = 180.0 if recipe.symmetry.round else min(45.0, recipe.symmetry.period_deg / 2.0)
    lo = 0.0
    for _ in range(30):
        mid = (lo + hi) / 2
        if fits(mid) and fits(-mid):
            lo = mid
        else:
            hi = mid
    return lo


def lateral_correction(peg_vertices: np.ndarray, opening: BaseGeometry, iterations: int = 60):
    """Smallest-ish translation (mm, (2,)) that brings the peg vertices inside the opening."""
    shift = np.zeros(2)
    boundary = opening.boundary
    for _ in range(iterations):
        pts = peg_vertices + shift
        ex = max_excursion(pts, opening)
        if ex <= 0:
            return shift
        worst = pts[
            np.argmax(
                shapely.distance(boundary, shapely.points(pts[:, 0], pts[:, 1]))
                * ~shapely.contains_xy(opening, pts[:, 0], pts[:, 1])
            )
        ]
        nearest = shapely.ops.nearest_points(boundary, shapely.Point(worst))[0]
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


class _Stroke:
    """The force-depth profile of one stroke, as the force-limited controller drives it: a
    sample at or above the limit ends the stroke there, capped at the limit."""

    def __init__(self, limit_n: float, stall_stiffness: float):
        self.limit = limit_n
        self.stall_stiffness = stall_stiffness
        self.profile: list[tuple[float, float, float]] = []
        self.peak = 0.0

    def push(self, depth_mm: float, fz: float, flat: float = 0.0) -> bool:
        """Add a sample; False (and the sample capped at the limit) when it reaches it."""
        stalled = fz >= self.limit
        fz = min(fz, self.limit)
        self.peak = max(self.peak, fz)
        self.profile.append((depth_mm, fz, flat))
        return not stalled

    def stall(self, depth_mm: float, flat: float = 0.0) -> None:
        """A rigid stop at ``depth_mm``: the force climbs from where it is to the limit over
        the stop's compliance, then the controller halts."""
        start = self.profile[-1][1] if self.profile else 0.0
        travel = max(0.0, (self.limit - start) / self.stall_stiffness)
        for i in range(1, 5):
            if not self.push(depth_mm + travel * i / 4, start + (self.limit - start) * i / 4, flat):
                return


def _failed(
    stroke: _Stroke,
    stage: str,
    cause: str,
    depth: float,
    stop: float,
    detail,
    at_force_limit: bool = True,
) -> ContactOutcome:
    """A failed stroke; ``at_force_limit`` False for a failure the geometry decides (a
    wedge), whatever force the controller reached before it stopped."""
    return ContactOutcome(
        False, cause, depth, stroke.peak, stroke.profile, detail, stop, stage, at_force_limit
    )


def _turned_from(recipe: ConnectorRecipe, phi: float) -> str:
    """What a failure says of a peg turned by ``phi`` beyond what the part allows."""
    sym = recipe.symmetry
    if abs(phi) < 5.0:
        return ""
    if sym.order == 1:
        return f"; the peg is turned {abs(phi):.0f}° from the hole (no rotational symmetry)"
    return (
        f"; the peg is turned {abs(phi):.0f}° from the nearest of its {sym.order} symmetric turns"
    )


def simulate_insertion(
    recipe: ConnectorRecipe, T_h_p: SE2, params: ContactParams = ContactParams()
) -> ContactOutcome:
    """Push the peg, placed at ``T_h_p`` over the hole, to the recipe's insertion depth: the
    phases of the module docstring in order, the first that fails ending the stroke."""
    stroke = _Insertion(recipe, T_h_p, params)
    for phase in (stroke.capture, stroke.lead_in, stroke.entry, stroke.mating):
        failure = phase()
        if failure is not None:
            return failure
    return stroke.inserted()


class _Insertion:
    """One simulated stroke: what each phase finds is kept for the next (mm, N, degrees)."""

    def __init__(self, recipe: ConnectorRecipe, T_h_p: SE2, params: ContactParams):
        self.recipe, self.T_h_p, self.params = recipe, T_h_p, params
        self.proc, self.hole = recipe.process, recipe.hole
        self.mu, self.limit = params.friction, recipe.process.force_limit_n
        self.stroke = _Stroke(self.limit, params.stall_stiffness_n_per_mm)
        self.peg_local = _vertices(recipe.peg.outline_polygon())
        self.opening = self.hole.opening_polygon()
        self.phi = symmetric_turn_deg(recipe, T_h_p.theta_deg)
        self.turned_note = _turned_from(recipe, self.phi)
        self.detail: dict[str, float] = {"offset_mm": math.hypot(T_h_p.x_mm, T_h_p.y_mm)}
        self.detail["rotation_deg"] = self.phi
        self.depth = 0.0

    def _failed(self, stage: str, cause: str, depth: float, stop: float, **kw) -> ContactOutcome:
        return _failed(self.stroke, stage, cause, depth, stop, self.detail, **kw)

    def capture(self) -> ContactOutcome | None:
        """Phase 1: the tip must land within the opening grown by both chamfers."""
        hole, peg = self.hole, self.recipe.peg
        placed = SE2(self.T_h_p.x_mm, self.T_h_p.y_mm, self.phi).apply(self.peg_local)
        outside = max_excursion(placed, self.opening.buffer(hole.chamfer_mm + peg.tip_chamfer_mm))
        self.detail["capture_excess_mm"] = outside
        if outside <= 0:
            return None
        envelope = self.opening.convex_hull.buffer(hole.chamfer_mm + peg.tip_chamfer_mm)
        on_key = max_excursion(placed, envelope) <= 0
        where = "on a key or wall inside the opening" if on_key else "on the housing face"
        self.stroke.stall(0.0)
        return self._failed(
            "face",
            f"missed the chamfer: the tip lands {outside:.2f} mm outside the lead-in, {where}; "
            f"stalled at the {self.limit:.1f} N force limit{self.turned_note}",
            0.0,
            0.0,
        )

    def lead_in(self) -> ContactOutcome | None:
        """Phase 2: the chamfer centres and turns the peg against the controller's stiffness."""
        proc, T, phi, mu = self.proc, self.T_h_p, self.phi, self.mu
        phi_fit = rotation_tolerance_deg(self.recipe)
        turn = max(0.0, abs(phi) - phi_fit)
        phi_after = math.copysign(min(abs(phi), phi_fit), phi)
        shift = lateral_correction(
            SE2(T.x_mm, T.y_mm, phi_after).apply(self.peg_local), self.opening
        )
        delta = float(np.linalg.norm(shift))
        lever = max(float(np.max(np.hypot(*self.peg_local.T))), 1e-3)
        fits_turned = max_excursion(SE2(0, 0, phi).apply(self.peg_local), self.opening) <= 0
        # a peg whose outline fits at its turn is not turned by the lead-in: only a feature can
        # stop it (entry); otherwise the chamfer must turn it against the rotational stiffness
        rot_force = 0.0 if fits_turned else proc.rotational_stiffness_nmm_per_deg * turn / lever
        self.f_lat = f_lat = proc.lateral_stiffness_n_per_mm * delta + rot_force
        tan_a = math.tan(math.radians(self.hole.chamfer_angle_deg))
        self.detail.update(
            lateral_correction_mm=delta,
            rotation_correction_deg=turn,
            rotation_tolerance_deg=phi_fit,
            lateral_force_n=f_lat,
        )
        self.chamfer_depth = chamfer_depth = self.hole.chamfer_mm / tan_a
        # where the lead-in puts the peg: moved by the correction, turned as far as it turns
        self.seated = SE2(
            T.x_mm + float(shift[0]), T.y_mm + float(shift[1]), phi if fits_turned else phi_after
        )
        if f_lat > 0 and mu * tan_a >= 1.0:
            self.stroke.stall(0.0)
            return self._failed(
                "wedged",
                f"wedged on the chamfer: friction {mu} locks a "
                f"{self.hole.chamfer_angle_deg:.0f}° lead-in",
                0.0,
                0.0,
                at_force_limit=False,
            )
        f_chamfer = f_lat * (tan_a + mu) / (1.0 - mu * tan_a) if f_lat > 0 else 0.0
        steps = max(2, int(math.ceil(chamfer_depth / self.params.depth_step_mm)))
        for i in range(1, steps + 1):
            if not self.stroke.push(
                chamfer_depth * i / steps, f_chamfer * i / steps, f_lat * i / steps
            ):
                cause = (
                    f"jammed in the lead-in: turning the peg {turn:.2f}° beyond its "
                    f"{phi_fit:.2f}° tolerance needs Fz {f_chamfer:.1f} N; stalled at the "
                    f"{self.limit:.1f} N force limit{self.turned_note}"
                    if turn > 0 and rot_force > 0.5 * f_lat
                    else f"force limit on the chamfer: centring {delta:.2f} mm needs Fz "
                    f"{f_chamfer:.1f} N > limit {self.limit:.1f} N"
                )
                return self._failed("lead_in", cause, 0.0, chamfer_depth * i / steps)
        return None

    def entry(self) -> ContactOutcome | None:
        """Phase 3 (Whitney): the tilt the lateral force leaves may wedge the peg at entry."""
        params, mu = self.params, self.mu
        self.hit = feature_collision(self.recipe, self.seated)
        self.feature_stop = self.hit[1] if self.hit is not None else math.inf
        big_d, small_d = narrow_clearance(self.recipe)
        self.gap = gap = max(big_d - small_d, 1e-6)
        self.tilt = tilt = (
            self.f_lat * params.compliance_center_mm / params.tilt_stiffness_nmm_per_rad
        )
        self.two_point = two_point = gap / tilt if tilt > 0 else math.inf
        self.detail.update(tilt_rad=tilt, two_point_depth_mm=two_point, clearance_ratio=gap / big_d)
        if two_point < mu * big_d and two_point < self.feature_stop:
            self.stroke.stall(self.chamfer_depth + two_point)
            return self._failed(
                "wedged",
                f"wedged at {two_point:.2f} mm: tilt {math.degrees(tilt):.2f}° "
                f"exceeds c/μ ({math.degrees(gap / big_d / mu):.2f}°)",
                two_point,
                self.chamfer_depth + two_point,
                at_force_limit=False,
            )
        return None

    def mating(self) -> ContactOutcome | None:
        """Phases 4 and 5: down the walls to the seat, past features and the detents."""
        proc, params, mu, limit = self.proc, self.params, self.mu, self.limit
        f_guided = mu * self.f_lat  # the controller's lateral preload, rubbing on the wall
        depth = 0.0
        while depth < proc.insertion_depth_mm - 1e-9:
            depth = self.depth = min(depth + params.depth_step_mm, proc.insertion_depth_mm)
            if depth > self.feature_stop:
                return self._feature_stop()
            f_z = params.obstruction_n + f_guided
            if depth > self.two_point:
                wall = (
                    params.tilt_stiffness_nmm_per_rad
                    * max(0.0, self.tilt - self.gap / depth)
                    / depth
                )
                f_z += 2 * mu * wall
            to_go = proc.insertion_depth_mm - depth
            if to_go < 1.0:  # the detents: a bump rising to the mating force at the seat
                f_z += proc.insertion_force_n * math.sin(0.5 * math.pi * (1.0 - to_go))
            if not self.stroke.push(self.chamfer_depth + depth, f_z, 0.0):
                jammed = f_z > proc.insertion_force_n + f_guided + 1e-9
                what = (
                    f"jammed at {depth:.2f} mm depth"
                    if jammed
                    else f"force limit at {depth:.2f} mm depth, in the connector's detents"
                )
                return self._failed(
                    "walls" if jammed else "detents",
                    f"{what}: Fz {f_z:.1f} N > limit {limit:.1f} N",
                    depth,
                    self.chamfer_depth + depth,
                )
        return None

    def _feature_stop(self) -> ContactOutcome:
        stop, T = self.feature_stop, self.T_h_p
        self.stroke.stall(self.chamfer_depth + stop)
        return self._failed(
            "feature",
            f"stopped by the hole's {self.hit[0]} at {stop:.2f} mm depth: the peg does "
            f"not clear it (turned {self.phi:.1f}°, off {math.hypot(T.x_mm, T.y_mm):.2f} "
            f"mm); stalled at the {self.limit:.1f} N force limit{self.turned_note}",
            stop,
            self.chamfer_depth + stop,
        )

    def inserted(self) -> ContactOutcome:
        stroke = self.stroke
        return ContactOutcome(
            True,
            "inserted",
            self.depth,
            stroke.peak,
            stroke.profile,
            self.detail,
            self.chamfer_depth + self.depth,
        )
