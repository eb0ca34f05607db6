"""Pydantic models of connector recipes and cell configs, and their YAML loaders.

A connector is data: a new connector is a new YAML file under ``recipes/connectors``.
All lengths are millimetres, angles degrees, forces newtons. Unknown keys are errors, and
every error names the file, the field path and what was expected.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import re
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import shapely
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)
from shapely.geometry.base import BaseGeometry

from cell import geometry
from cell.errors import RecipeError
from cell.reversal import needs_reversal
from cell.symmetry import Symmetry, feature_layers, symmetry_of, tolerance_for_clearance

#: GelSight Mini sensing area (tactile_mnist constants; gsrobotics): width × height in mm.
GELSIGHT_MINI_FOV_MM = (18.88, 14.16)

#: the largest length a recipe or cell may name (mm): a cell's whole reach; past it a value
#: is a typo or an attack (1e308 mm), never a connector
MAX_MM = 2000.0
PositiveMm = Annotated[float, Field(gt=0, le=MAX_MM)]
NonNegativeMm = Annotated[float, Field(ge=0, le=MAX_MM)]
CoordinateMm = Annotated[float, Field(ge=-MAX_MM, le=MAX_MM)]
PointMm = Annotated[list[CoordinateMm], Field(min_length=2, max_length=2)]
_NAME = re.compile(r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*$")


def _file_name(value: str) -> str:
    if not _NAME.fullmatch(value) or len(value) > 64:
        raise ValueError(
            "must be a name that is also a file name: up to 64 letters, digits, '_', '-' and "
            "inner dots, no path"
        )
    return value


#: a name that is also a file name (run ids and log files are made of it): no path
SafeName = Annotated[str, AfterValidator(_file_name)]
#: the largest force (N) a recipe may allow: the wrist F/T sensors' range (Robotiq FT 300)
MAX_FORCE_N = 300.0
#: the most bytes, nested levels and alias expansions a recipe or cell file may have
MAX_FILE_BYTES = 1 << 20
MAX_NESTING = 40
MAX_ALIASES = 100
MAX_EXPANDED_NODES = 100_000


class StrictModel(BaseModel):
    """Base for every recipe model: unknown keys are rejected, models are immutable, and
    values are taken as written (no ``true`` read as 1.0, no ``"12"`` read as 12, no
    infinities or NaN)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# ------------------------------------------------------------------------------ shapes


class Placed(StrictModel):
    """Where a primitive sits in its part frame: turned by ``angle_deg`` about the origin,
    then moved to ``center_mm`` (default: centred, unturned)."""

    center_mm: PointMm = [0.0, 0.0]
    angle_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0

    def _placed(self, shape: BaseGeometry) -> BaseGeometry:
        if self.center_mm == [0.0, 0.0] and self.angle_deg == 0.0:
            return shape
        return geometry.place(shape, self.center_mm, self.angle_deg)


class CircleShape(Placed):
    shape: Literal["circle"]
    diameter_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return self._placed(geometry.circle(self.diameter_mm))


class RingShape(Placed):
    """An annulus: a circle with a concentric circular hole (a coaxial shell)."""

    shape: Literal["ring"]
    outer_diameter_mm: PositiveMm
    inner_diameter_mm: PositiveMm

    @model_validator(mode="after")
    def _inner_inside(self) -> RingShape:
        if self.inner_diameter_mm >= self.outer_diameter_mm:
            raise ValueError(
                f"inner_diameter_mm {self.inner_diameter_mm} must be below outer_diameter_mm "
                f"{self.outer_diameter_mm}"
            )
        return self

    def to_polygon(self) -> BaseGeometry:
        ring = geometry.circle(self.outer_diameter_mm).difference(
            geometry.circle(self.inner_diameter_mm)
        )
        return self._placed(ring)


class RectangleShape(Placed):
    shape: Literal["rectangle"]
    width_mm: PositiveMm
    height_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return self._placed(geometry.rectangle(self.width_mm, self.height_mm))


class RoundedRectangleShape(Placed):
    """Rectangle with rounded corners; ``corner_radius_mm = height_mm / 2`` is a stadium."""

    shape: Literal["rounded_rectangle"]
    width_mm: PositiveMm
    height_mm: PositiveMm
    corner_radius_mm: NonNegativeMm

    @model_validator(mode="after")
    def _radius_fits(self) -> RoundedRectangleShape:
        limit = min(self.width_mm, self.height_mm) / 2
        if self.corner_radius_mm > limit + 1e-9:
            raise ValueError(
                f"corner_radius_mm {self.corner_radius_mm} exceeds half the smaller side ({limit})"
            )
        return self

    def to_polygon(self) -> BaseGeometry:
        return self._placed(
            geometry.rounded_rectangle(self.width_mm, self.height_mm, self.corner_radius_mm)
        )


class StadiumShape(Placed):
    """Rectangle with fully rounded short ends."""

    shape: Literal["stadium"]
    width_mm: PositiveMm
    height_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        r = min(self.width_mm, self.height_mm) / 2
        return self._placed(geometry.rounded_rectangle(self.width_mm, self.height_mm, r))


class PolygonShape(Placed):
    """A polygon from its vertices (mm), with optional holes (each a list of vertices)."""

    shape: Literal["polygon"]
    points_mm: list[PointMm] = Field(min_length=3, max_length=1000)
    holes_mm: list[Annotated[list[PointMm], Field(min_length=3, max_length=1000)]] = Field(
        default=[], max_length=20
    )

    @model_validator(mode="after")
    def _simple(self) -> PolygonShape:
        poly = geometry.polygon(self.points_mm, self.holes_mm)
        if not poly.is_valid or poly.area <= 0:
            raise ValueError(
                "points_mm (and holes_mm) must describe a simple polygon with non-zero area, "
                "its holes inside it and apart"
            )
        return self

    def to_polygon(self) -> BaseGeometry:
        return self._placed(geometry.polygon(self.points_mm, self.holes_mm))


Primitive = Annotated[
    CircleShape | RingShape | RectangleShape | RoundedRectangleShape | StadiumShape | PolygonShape,
    Field(discriminator="shape"),
]


class CompositeShape(StrictModel):
    """A shape built from placed primitives: the union of ``union``, cut to the intersection
    with every shape of ``intersect`` (a D-shape: a circle intersected with a rectangle), less
    the union of ``subtract`` (a notch, a key slot, a ring's bore). The result may have holes
    or several pieces (a shell around a centre pin)."""

    shape: Literal["composite"]
    union: list[Primitive] = Field(min_length=1, max_length=50)
    intersect: list[Primitive] = Field(default=[], max_length=50)
    subtract: list[Primitive] = Field(default=[], max_length=50)

    @model_validator(mode="after")
    def _not_empty(self) -> CompositeShape:
        shape = self.to_polygon()
        if shape.is_empty or shape.area <= 1e-6 or not shape.is_valid:
            raise ValueError("the composite shape is empty (its subtract or intersect removes all)")
        return self

    def to_polygon(self) -> BaseGeometry:
        shape = shapely.union_all([s.to_polygon() for s in self.union])
        for s in self.intersect:
            shape = shape.intersection(s.to_polygon())
        if self.subtract:
            shape = shape.difference(shapely.union_all([s.to_polygon() for s in self.subtract]))
        # on a 1 nm grid: pieces that touch merge (0.1 + 0.2 is not 0.3 in floating point)
        return geometry.areal(shapely.set_precision(shape, 1e-6))


Shape = Annotated[
    CircleShape
    | RingShape
    | RectangleShape
    | RoundedRectangleShape
    | StadiumShape
    | PolygonShape
    | CompositeShape,
    Field(discriminator="shape"),
]


class Feature(StrictModel):
    """A region inside an outline whose surface lies ``depth_mm`` behind the contact face.

    On a peg: a recess in the tip (the USB-C plug's tongue slot). On a hole: a boss standing
    inside the opening whose top is ``depth_mm`` below the housing face (the USB-C tongue).
    """

    name: Annotated[str, Field(max_length=64)]
    kind: Literal["recess", "boss"]
    shape: Shape
    center_mm: PointMm = [0.0, 0.0]
    angle_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    depth_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return geometry.place(self.shape.to_polygon(), self.center_mm, self.angle_deg)


class Peg(StrictModel):
    """The peg tip's cross-section in the peg frame ``p`` (origin on the insertion axis)."""

    outline: Shape
    tip_chamfer_mm: Annotated[float, Field(ge=0, le=1.5)] = 0.0
    features: list[Feature] = Field(default=[], max_length=50)

    def outline_polygon(self) -> BaseGeometry:
        return self.outline.to_polygon()


class Hole(StrictModel):
    """The hole face in the hole frame ``h``: the opening in a flat housing face."""

    opening: Shape
    chamfer_mm: Annotated[float, Field(ge=0, le=1.5)] = Field(
        description="lead-in chamfer width around the opening (mm)"
    )
    chamfer_angle_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        default=45.0, description="angle between the chamfer surface and the insertion axis"
    )
    depth_mm: PositiveMm
    face: Shape | None = Field(
        default=None, description="outline of the flat housing face; None = fills the sensor"
    )
    features: list[Feature] = Field(default=[], max_length=50)

    def opening_polygon(self) -> BaseGeometry:
        return self.opening.to_polygon()


#: the process fields derived from the drawing when a recipe leaves them out
DERIVED_FIELDS = (
    "press_depth_mm",
    "z_threshold_mm",
    "icp_init_step_deg",
    "insertion_depth_mm",
    "force_limit_n",
)


class Process(StrictModel):
    """Process parameters of the cycle and the estimator (paper, Sec. IV and Alg. 1).

    Every field may be left out: a recipe is then only its drawing. The fields marked
    *derived* get their defaults from the geometry (see :func:`derived_process`).
    """

    approach_height_mm: Annotated[float, Field(gt=0, le=200)] = 5.0
    #: derived: 0.8 mm, or less where a hole feature's top is shallower (the gel must not
    #: reach it)
    press_depth_mm: Annotated[float, Field(gt=0, le=2.0)] | None = None
    # the paper's fixed height cut; the touch2insert estimator uses it with `threshold: fixed`
    # (its default, `threshold: plateau`, cuts at a fraction of the local plateau instead);
    # derived: 3/8 of the press depth
    z_threshold_mm: Annotated[float, Field(gt=0, le=2.0)] | None = None
    dbscan_eps_mm: Annotated[float, Field(gt=0, le=5.0)] = 0.25
    dbscan_min_samples: Annotated[int, Field(ge=1, le=1000)] = 6
    # at least 1°: 360 registration starts; finer steps only cost time. Derived from the
    # symmetry order: 10°, finer for parts of period below 40° (four starts a period), 30°
    # for a round part (its rotation is not estimated)
    icp_init_step_deg: Annotated[float, Field(ge=1, le=180)] | None = None
    icp_max_iterations: Annotated[int, Field(ge=1, le=1000)] = 40
    icp_inlier_distance_mm: Annotated[float, Field(gt=0, le=5.0)] = 0.12
    lateral_stiffness_n_per_mm: Annotated[float, Field(gt=0, le=10_000)] = 1.0
    rotational_stiffness_nmm_per_deg: Annotated[float, Field(gt=0, le=100_000)] = 20.0
    #: derived: the hole depth less a tenth of it (at least 0.5 mm)
    insertion_depth_mm: Annotated[float, Field(gt=0, le=100)] | None = None
    insertion_force_n: Annotated[float, Field(gt=0, le=MAX_FORCE_N)] = Field(
        default=4.0, description="nominal mating force (detents), felt at the end of the stroke"
    )
    #: derived: twice the insertion force, at least 15 N
    force_limit_n: Annotated[float, Field(gt=0, le=MAX_FORCE_N)] | None = None
    retouch_retries: Annotated[int, Field(ge=0, le=10)] = 2
    retouch_offset_mm: Annotated[float, Field(ge=0, le=10)] = 0.5
    min_confidence: Annotated[float, Field(ge=0, le=1)] = 0.6

    @field_validator(*DERIVED_FIELDS, mode="before")
    @classmethod
    def _written_or_left_out(cls, value: Any) -> Any:
        # runs only for a field that is written: null is a forgotten value, not "derive it"
        if value is None:
            raise ValueError("write a number, or leave the field out to derive it")
        return value

    @model_validator(mode="after")
    def _force_limit_allows_the_mating(self) -> Process:
        if self.force_limit_n is not None and self.force_limit_n <= self.insertion_force_n:
            raise ValueError(
                f"force_limit_n ({self.force_limit_n} N) must exceed insertion_force_n "
                f"({self.insertion_force_n} N): every insertion would trip the limit"
            )
        return self


def derived_process(process: Process, hole: Hole, sym: Symmetry) -> Process:
    """``process`` with every field it leaves out filled from the geometry."""
    bosses = [f.depth_mm for f in hole.features if f.kind == "boss"]
    press = min([0.8, 0.75 * hole.depth_mm, *(0.75 * d for d in bosses)])
    if process.press_depth_mm is not None:
        press = process.press_depth_mm
    step = 30.0 if sym.round else min(10.0, sym.period_deg / 4.0)
    depth = hole.depth_mm
    derived = {
        "press_depth_mm": press,
        "z_threshold_mm": 0.375 * press,
        "icp_init_step_deg": max(1.0, step),
        "insertion_depth_mm": max(0.5 * depth, depth - max(0.5, 0.1 * depth)),
        "force_limit_n": max(15.0, 2.0 * process.insertion_force_n),
    }
    missing = {k: v for k, v in derived.items() if getattr(process, k) is None}
    return process.model_copy(update=missing) if missing else process


def _symmetry_value(value: int | str | None) -> int | str | None:
    if value is None:
        raise ValueError("write round, none or a period, or leave the field out")
    try:
        Symmetry.from_recipe_value(value)
    except (ValueError, TypeError):
        raise ValueError(
            "must be round (or 360), none, or a period in degrees that divides 360 "
            "(180, 120, 90, 72, 60, ...)"
        ) from None
    return value


class ConnectorRecipe(StrictModel):
    """One connector: peg, hole, symmetry and process (see ``recipes/connectors``).

    The part's rotational symmetry is computed from the drawing (:attr:`symmetry`);
    ``symmetry_deg``, when given, must agree with it. A left-out process field is derived
    from the drawing (:func:`derived_process`).
    """

    name: SafeName
    description: Annotated[str, Field(max_length=2000)] = ""
    symmetry_deg: Annotated[
        int | Literal["none", "round"] | None, BeforeValidator(_symmetry_value)
    ] = None
    peg: Peg
    hole: Hole
    process: Process = Process()
    _symmetry: Symmetry = PrivateAttr(default=Symmetry(1))
    _reversal: bool = PrivateAttr(default=False)

    @property
    def symmetry(self) -> Symmetry:
        """The rotational symmetry of the part, from its geometry."""
        return self._symmetry

    @property
    def reversal_touch(self) -> bool:
        """Whether the cell confirms a trusted estimate with a second hole touch turned 180°
        and inserts on their mean: a part whose rotation rests on one small feature, from its
        geometry (:func:`cell.reversal.needs_reversal`)."""
        return self._reversal

    def symmetry_layers(self) -> list[BaseGeometry]:
        """The cross-sections the symmetry is judged on: peg outline, hole opening and one
        layer per kind of feature of either."""
        return [
            self.peg.outline_polygon(),
            self.hole.opening_polygon(),
            *feature_layers(self.peg.features),
            *feature_layers(self.hole.features),
        ]

    @model_validator(mode="after")
    def _geometry_is_possible(self) -> ConnectorRecipe:
        peg, opening = self.peg.outline_polygon(), self.hole.opening_polygon()
        fov_w, fov_h = GELSIGHT_MINI_FOV_MM
        for label, shp in (("peg.outline", peg), ("hole.opening", opening)):
            minx, miny, maxx, maxy = shp.bounds
            if maxx - minx > fov_w or maxy - miny > fov_h:
                raise ValueError(
                    f"{label} ({maxx - minx:.2f} × {maxy - miny:.2f} mm) is larger than the "
                    f"sensor's field of view ({fov_w} × {fov_h} mm)"
                )
            reach_x, reach_y = max(-minx, maxx), max(-miny, maxy)
            if reach_x > fov_w / 2 or reach_y > fov_h / 2:
                raise ValueError(
                    f"{label} reaches {reach_x:.2f} mm along x and {reach_y:.2f} mm along y "
                    f"from the part's origin, but a touch is centred on it and sees "
                    f"±{fov_w / 2:g} × ±{fov_h / 2:g} mm: draw the cross-section about the "
                    "part's axis"
                )
        if not opening.buffer(1e-6).contains(peg):
            raise ValueError(
                "peg.outline does not fit inside hole.opening (peg larger than hole or "
                "negative clearance)"
            )
        for i, feat in enumerate(self.peg.features):
            if not peg.buffer(1e-6).contains(feat.to_polygon()):
                raise ValueError(f"peg.features[{i}] ({feat.name}) lies outside peg.outline")
        for i, feat in enumerate(self.hole.features):
            if not opening.buffer(1e-6).contains(feat.to_polygon()):
                raise ValueError(f"hole.features[{i}] ({feat.name}) lies outside hole.opening")
            if feat.depth_mm >= self.hole.depth_mm:
                raise ValueError(f"hole.features[{i}] ({feat.name}) is deeper than the hole")
        if self.hole.face is not None and not self.hole.face.to_polygon().contains(
            opening.buffer(self.hole.chamfer_mm)
        ):
            raise ValueError("hole.face must contain the opening and its chamfer")
        tol = tolerance_for_clearance(self.clearance_mm())
        sym = symmetry_of(self.symmetry_layers(), tol)
        if self.symmetry_deg is not None:
            declared = Symmetry.from_recipe_value(self.symmetry_deg)
            if declared != sym:
                raise ValueError(
                    f"symmetry_deg: declared {self.symmetry_deg!r} ({declared.label()}), but "
                    f"the drawing (peg.outline, hole.opening and their features) has symmetry "
                    f"{sym.label()} within {tol:.3f} mm; write symmetry_deg: "
                    f"{sym.as_recipe_value()!r} or leave it out"
                )
        self._symmetry = sym
        self._reversal = needs_reversal([peg, opening], sym)
        process = derived_process(self.process, self.hole, sym)
        if process.force_limit_n <= process.insertion_force_n:
            raise ValueError(
                f"process.force_limit_n ({process.force_limit_n} N) must exceed "
                f"process.insertion_force_n ({process.insertion_force_n} N)"
            )
        if process.insertion_depth_mm > self.hole.depth_mm:
            raise ValueError("process.insertion_depth_mm exceeds hole.depth_mm")
        object.__setattr__(self, "process", process)  # frozen: the derived defaults filled in
        return self

    def clearance_mm(self) -> float:
        """Smallest gap between peg outline and opening when centred (mm)."""
        opening = self.hole.opening_polygon()
        return float(opening.boundary.distance(self.peg.outline_polygon().boundary))

    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON of this recipe."""
        canon = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(canon).hexdigest()


# -------------------------------------------------------------------------- cell config


class PoseModel(StrictModel):
    x_mm: CoordinateMm = 0.0
    y_mm: CoordinateMm = 0.0
    theta_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0

    def to_se2(self) -> geometry.SE2:
        return geometry.SE2(self.x_mm, self.y_mm, self.theta_deg)


class PluginChoice(StrictModel):
    """The plugin for one role, by entry-point name, and its parameters."""

    ROLE: ClassVar[str] = ""
    plugin: str
    params: dict[str, Any] = {}

    @field_validator("plugin")
    @classmethod
    def _installed(cls, name: str) -> str:
        """A plugin name must be one registered for the role (``cell plugins list``)."""
        if not cls.ROLE:
            return name
        from cell import registry  # entry points are read only when a config is validated

        known = sorted(info.name for info in registry.available(cls.ROLE))
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(
                f"no {cls.ROLE} plugin named {name!r}; installed: {', '.join(known)}{hint}"
            )
        return name

    @model_validator(mode="after")
    def _params_fit_the_plugin(self) -> PluginChoice:
        """The params must fit the plugin's declared ``Params`` (plugins without one check
        their params when they are built)."""
        if not self.ROLE:
            return self
        from cell import registry
        from cell.params import params_problems

        model = registry.params_model(self.ROLE, self.plugin)
        if model is not None:
            problems = params_problems(model, dict(self.params), ("loopback:",))
            if problems:
                raise ValueError(f"{self.plugin} params: {'; '.join(problems)}")
        return self


class SensorChoice(PluginChoice):
    ROLE: ClassVar[str] = "sensor"


class RobotChoice(PluginChoice):
    ROLE: ClassVar[str] = "robot"


class EstimatorChoice(PluginChoice):
    ROLE: ClassVar[str] = "estimator"


class LoggerChoice(PluginChoice):
    ROLE: ClassVar[str] = "logger"


class Frames(StrictModel):
    """Fixed frames of the cell, planar (mm, degrees)."""

    T_w_jig: PoseModel = Field(description="peg frame in the jig, in the world")
    T_w_hole_nominal: PoseModel = Field(description="hole pose from vision, in the world")
    T_ee_sensor: PoseModel = Field(description="sensor mount on the end effector")
    T_p_ee: PoseModel = Field(description="end effector in the peg frame when grasped")
    safe_height_mm: PositiveMm = 50.0


class Simulation(StrictModel):
    """How the simulated world perturbs the true hole each cycle (paper's real protocol)."""

    hole_offset_mm: NonNegativeMm = 4.0
    hole_rotation_deg: Annotated[float, Field(ge=0, le=360)] = 360.0


class Loopback(StrictModel):
    """Run the real plugins against this machine's device simulators (one shared world).

    ``tactile`` holds the simulated sensor's noise params (``taxim_sim``), ``contact`` the
    contact model's (``friction_coefficient``, ...); plugin params written ``loopback:NAME``
    receive the simulator's address (see ``plugins/simulators/loopback_cell.py``).
    """

    surface_z_mm: CoordinateMm = 100.0
    tactile: dict[str, Any] = {}
    contact: dict[str, Any] = {}


class CellConfig(StrictModel):
    """A cell: one plugin per role, the fixed frames, and (for simulation) the perturbation."""

    name: SafeName
    sensor: SensorChoice
    robot: RobotChoice
    estimator: EstimatorChoice
    logger: LoggerChoice
    frames: Frames
    simulation: Simulation | None = None
    loopback: Loopback | None = None
    state_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 30.0

    def content_hash(self) -> str:
        canon = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(canon).hexdigest()


# ------------------------------------------------------------------------------ loading


#: errors listed per file; the rest are counted (a mangled file must not print pages)
MAX_ERRORS = 6


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The field names of the model reached by following ``loc`` from ``model`` (empty when
    it cannot be told, e.g. through a plain dict). A union member is chosen by its tag, as
    pydantic writes it into ``loc``."""
    candidates: list[type[BaseModel]] = [model]
    for part in loc:
        if isinstance(part, int):
            continue
        tagged = [m for m in candidates if _tag_of(m) == part]
        if tagged:
            candidates = tagged
            continue
        if len(candidates) != 1 or part not in candidates[0].model_fields:
            return []
        annotation = candidates[0].model_fields[part].annotation
        candidates = [
            a for a in _flatten(annotation) if isinstance(a, type) and issubclass(a, BaseModel)
        ]
    return list(candidates[0].model_fields) if len(candidates) == 1 else []


def _tag_of(model: type[BaseModel]) -> Any:
    """The value of a union member's literal tag field (``shape``, ``kind``), or None."""
    for name in ("shape", "kind", "op"):
        field = model.model_fields.get(name)
        if field is not None and typing.get_origin(field.annotation) is Literal:
            return typing.get_args(field.annotation)[0]
    return None


def _flatten(annotation: Any) -> list[Any]:
    """Every type inside a (possibly nested) Annotated / Union / Optional / list annotation."""
    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    return [t for a in args for t in _flatten(a)]


def _did_you_mean(model: type[BaseModel] | None, loc: tuple) -> str:
    """ "; did you mean 'x'?" for a misspelt key, when the model at its place has a close field."""
    if model is None or not loc or not isinstance(loc[-1], str):
        return ""
    close = difflib.get_close_matches(loc[-1], _fields_at(model, loc[:-1]), n=1, cutoff=0.7)
    return f"; did you mean {close[0]!r}?" if close else ""


def _format_errors(path: Path, err: ValidationError, model: type[BaseModel] | None = None) -> str:
    errors = err.errors()
    lines = [f"{path}: {len(errors)} error(s)"]
    for e in errors[:MAX_ERRORS]:
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-after"))
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not part of the schema)" + _did_you_mean(model, e["loc"])
        elif e["type"] == "missing":
            msg = "missing required field"
        elif e["type"] == "literal_error":
            msg = f"expected {e.get('ctx', {}).get('expected', 'one of the allowed values')}"
        msg = msg.removeprefix("Value error, ")
        if e["type"] not in ("extra_forbidden", "missing") and "input" in e:
            if not isinstance(e["input"], dict | list) and repr(e["input"]) not in msg:
                msg = f"{msg} (got {_short(e['input'])})"
        lines.append(f"  {loc or '<root>'}: {msg[:200]}")
    if len(errors) > MAX_ERRORS:
        lines.append(f"  ... and {len(errors) - MAX_ERRORS} more")
    return "\n".join(lines)


class _BoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses what a recipe never needs and an attack does: nesting
    past MAX_NESTING, more than MAX_ALIASES alias uses (an anchor bomb), and duplicate keys
    (YAML silently keeps the last one)."""

    def __init__(self, stream) -> None:
        super().__init__(stream)
        self._depth = 0
        self._aliases = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                mark = self.peek_event().start_mark
                raise yaml.YAMLError(f"more than {MAX_ALIASES} aliases (line {mark.line + 1})")
        self._depth += 1
        try:
            if self._depth > MAX_NESTING:
                mark = self.peek_event().start_mark
                raise yaml.YAMLError(f"nested deeper than {MAX_NESTING} (line {mark.line + 1})")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_node(self):
        node = super().get_single_node()
        if node is not None:
            size = self._expanded_size(node, {})
            if size > MAX_EXPANDED_NODES:
                raise yaml.YAMLError(
                    f"expands to more than {MAX_EXPANDED_NODES} values through its aliases "
                    "(an alias bomb?)"
                )
        return node

    def _expanded_size(self, node, memo: dict[int, int]) -> int:
        """Values the document holds once every alias is expanded (shared nodes counted at
        each use, computed once each)."""
        if id(node) in memo:
            return memo[id(node)]
        memo[id(node)] = MAX_EXPANDED_NODES + 1  # a cycle expands without end
        if isinstance(node, yaml.MappingNode):
            size = 1 + sum(
                self._expanded_size(k, memo) + self._expanded_size(v, memo) for k, v in node.value
            )
        elif isinstance(node, yaml.SequenceNode):
            size = 1 + sum(self._expanded_size(v, memo) for v in node.value)
        else:
            size = 1
        memo[id(node)] = size
        return size

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.setdefault(key, key_node.start_mark.line + 1)
            except TypeError:  # an unhashable key: the constructor reports it
                continue
            if first != key_node.start_mark.line + 1:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {_short(key)} (first on line {first})",
                    key_node.start_mark,
                )  # fmt: skip
        return super().construct_mapping(node, deep)


def _parse_yaml(text: bytes | str, source: str) -> Any:
    """Parse bounded YAML; every failure is one RecipeError naming ``source``."""
    if len(text) > MAX_FILE_BYTES:
        raise RecipeError(f"{source}: {len(text)} bytes; a recipe or cell file is at most 1 MiB")
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            bad = _short(text[exc.start : exc.start + 4])
            raise RecipeError(f"{source}: not UTF-8 text (byte {exc.start}: {bad})") from None
    try:
        return yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        detail = str(exc).replace("<unicode string>", source)
        lines = detail.splitlines()
        short = "\n  ".join(line[:200] for line in lines[:6])
        raise RecipeError(f"{source}: not valid YAML: {short}") from None
    except RecursionError:
        raise RecipeError(f"{source}: nested too deeply to read") from None


def _load_yaml(path: Path) -> Any:
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise RecipeError(f"{path}: larger than 1 MiB; not a recipe or cell file")
        raw = path.read_bytes()
    except OSError as exc:
        raise RecipeError(f"{path}: cannot read file ({exc.strerror})") from exc
    data = _parse_yaml(raw, str(path))
    if not isinstance(data, dict):
        raise RecipeError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _validate(data: Any, source: str, model: type[StrictModel]) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(_format_errors(Path(source), exc, model)) from None
    except RecursionError:
        raise RecipeError(f"{source}: nested too deeply to validate") from None
    except (ValueError, TypeError, ArithmeticError) as exc:  # e.g. geometry on extreme input
        raise RecipeError(f"{source}: invalid geometry ({type(exc).__name__}: {exc})") from None


def _load_model(path: str | Path, model: type[StrictModel]) -> Any:
    path = Path(path)
    return _validate(_load_yaml(path), str(path), model)


def from_text(text: bytes | str, source: str, model: type[StrictModel]) -> Any:
    """Validate YAML text (e.g. a run log's attachment); errors name ``source``."""
    return _validate(_parse_yaml(text, source), source, model)


def check_cell_for_recipe(
    cell: CellConfig, cell_path: str | Path, recipe: ConnectorRecipe, recipe_path: str | Path
) -> None:
    """Refuse a cell and a recipe that cannot run together, naming both fields: the arm
    travels sideways at the cell's safe height, so it must lie above the recipe's approach
    height (the peg would otherwise cross the housing below the height it approaches from)."""
    safe, approach = cell.frames.safe_height_mm, recipe.process.approach_height_mm
    if safe <= approach:
        raise RecipeError(
            f"{cell_path}: frames.safe_height_mm ({safe:g} mm) must be above "
            f"{recipe_path}: process.approach_height_mm ({approach:g} mm): the arm travels "
            "sideways at the safe height"
        )


def load_recipe(path: str | Path) -> ConnectorRecipe:
    """Load and validate a connector recipe; raises :class:`RecipeError`."""
    return _load_model(path, ConnectorRecipe)


#: a value a template leaves for its user to write (a device address, a port): a config
#: holding one is refused, so the cell never contacts an address nobody wrote
PLACEHOLDER = "SET-ME"


def placeholders(data: Any, where: str = "") -> list[str]:
    """Every ``field.path: value`` of ``data`` whose string value starts with PLACEHOLDER."""
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in placeholders(v, f"{where}{k}.")]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in placeholders(v, f"{where}{i}.")]
    if isinstance(data, str) and data.strip().startswith(PLACEHOLDER):
        return [f"{where.rstrip('.')}: {data.strip()}"]
    return []


def load_cell(path: str | Path) -> CellConfig:
    """Load and validate a cell config; raises :class:`RecipeError`, also for a template
    whose addresses are not set yet (values starting with ``SET-ME``)."""
    path = Path(path)
    data = _load_yaml(path)
    unset = placeholders(data)
    if unset:
        lines = "\n".join(f"  {u}" for u in unset[:MAX_ERRORS])
        raise RecipeError(
            f"{path}: a template: set these to your cell's values first (copy the file, edit "
            f"it, pass it with --cell):\n{lines}"
        )
    return _validate(data, str(path), CellConfig)


def load_any(path: str | Path) -> ConnectorRecipe | CellConfig:
    """Load a file as a cell config if it has plugin roles, else as a connector recipe."""
    data = _load_yaml(Path(path))
    return load_cell(path) if "sensor" in data and "robot" in data else load_recipe(path)


def json_schemas() -> dict[str, Any]:
    """The JSON Schemas of both file kinds."""
    return {
        "connector_recipe": ConnectorRecipe.model_json_schema(),
        "cell_config": CellConfig.model_json_schema(),
    }
