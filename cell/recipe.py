"""Pydantic models of connector recipes and cell configs, and their YAML loaders.

A connector is data: a new connector is a new YAML file under ``recipes/connectors``.
All lengths are millimetres, angles degrees, forces newtons. Unknown keys are errors, and
every error names the file, the field path and what was expected.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from shapely.geometry.base import BaseGeometry

from cell import geometry
from cell.errors import RecipeError

#: GelSight Mini sensing area (tactile_mnist constants; gsrobotics): width × height in mm.
GELSIGHT_MINI_FOV_MM = (18.88, 14.16)

PositiveMm = Annotated[float, Field(gt=0)]
NonNegativeMm = Annotated[float, Field(ge=0)]


class StrictModel(BaseModel):
    """Base for every recipe model: unknown keys are rejected, models are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ------------------------------------------------------------------------------ shapes


class CircleShape(StrictModel):
    shape: Literal["circle"]
    diameter_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return geometry.circle(self.diameter_mm)


class RectangleShape(StrictModel):
    shape: Literal["rectangle"]
    width_mm: PositiveMm
    height_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return geometry.rectangle(self.width_mm, self.height_mm)


class RoundedRectangleShape(StrictModel):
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
        return geometry.rounded_rectangle(self.width_mm, self.height_mm, self.corner_radius_mm)


class StadiumShape(StrictModel):
    """Rectangle with fully rounded short ends."""

    shape: Literal["stadium"]
    width_mm: PositiveMm
    height_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        r = min(self.width_mm, self.height_mm) / 2
        return geometry.rounded_rectangle(self.width_mm, self.height_mm, r)


class PolygonShape(StrictModel):
    shape: Literal["polygon"]
    points_mm: list[tuple[float, float]] = Field(min_length=3)

    @model_validator(mode="after")
    def _simple(self) -> PolygonShape:
        poly = geometry.polygon(self.points_mm)
        if not poly.is_valid or poly.area <= 0:
            raise ValueError("points_mm must describe a simple polygon with non-zero area")
        return self

    def to_polygon(self) -> BaseGeometry:
        return geometry.polygon(self.points_mm)


Shape = Annotated[
    CircleShape | RectangleShape | RoundedRectangleShape | StadiumShape | PolygonShape,
    Field(discriminator="shape"),
]


class Feature(StrictModel):
    """A region inside an outline whose surface lies ``depth_mm`` behind the contact face.

    On a peg: a recess in the tip (the USB-C plug's tongue slot). On a hole: a boss standing
    inside the opening whose top is ``depth_mm`` below the housing face (the USB-C tongue).
    """

    name: str
    kind: Literal["recess", "boss"]
    shape: Shape
    center_mm: tuple[float, float] = (0.0, 0.0)
    angle_deg: float = 0.0
    depth_mm: PositiveMm

    def to_polygon(self) -> BaseGeometry:
        return geometry.place(self.shape.to_polygon(), self.center_mm, self.angle_deg)


class Peg(StrictModel):
    """The peg tip's cross-section in the peg frame ``p`` (origin on the insertion axis)."""

    outline: Shape
    tip_chamfer_mm: Annotated[float, Field(ge=0, le=1.5)] = 0.0
    features: list[Feature] = []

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
    features: list[Feature] = []

    def opening_polygon(self) -> BaseGeometry:
        return self.opening.to_polygon()


class Process(StrictModel):
    """Process parameters of the cycle and the estimator (paper, Sec. IV and Alg. 1)."""

    approach_height_mm: PositiveMm = 5.0
    press_depth_mm: Annotated[float, Field(gt=0, le=2.0)] = 0.8
    # the paper's fixed height cut; the touch2insert estimator uses it with `threshold: fixed`
    # (its default, `threshold: plateau`, cuts at a fraction of the local plateau instead)
    z_threshold_mm: PositiveMm = 0.25
    dbscan_eps_mm: PositiveMm = 0.25
    dbscan_min_samples: Annotated[int, Field(ge=1)] = 6
    icp_init_step_deg: Annotated[float, Field(gt=0, le=180)] = 10.0
    icp_max_iterations: Annotated[int, Field(ge=1)] = 40
    icp_inlier_distance_mm: PositiveMm = 0.12
    lateral_stiffness_n_per_mm: PositiveMm = 1.0
    rotational_stiffness_nmm_per_deg: PositiveMm = 20.0
    insertion_depth_mm: PositiveMm
    insertion_force_n: PositiveMm = Field(
        default=4.0, description="nominal mating force (detents), felt at the end of the stroke"
    )
    force_limit_n: PositiveMm
    retouch_retries: Annotated[int, Field(ge=0, le=10)] = 2
    retouch_offset_mm: NonNegativeMm = 0.5
    min_confidence: Annotated[float, Field(ge=0, le=1)] = 0.6


class ConnectorRecipe(StrictModel):
    """One connector: peg, hole, symmetry and process (see ``recipes/connectors``)."""

    name: str
    description: str = ""
    symmetry_deg: Literal[360, 180, "none"]
    peg: Peg
    hole: Hole
    process: Process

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
        if self.process.insertion_depth_mm > self.hole.depth_mm:
            raise ValueError("process.insertion_depth_mm exceeds hole.depth_mm")
        return self

    def clearance_mm(self) -> float:
        """Smallest gap between peg outline and opening when centred (mm)."""
        opening = self.hole.opening_polygon()
        return float(opening.exterior.distance(self.peg.outline_polygon()))

    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON of this recipe."""
        canon = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(canon).hexdigest()


# -------------------------------------------------------------------------- cell config


class PoseModel(StrictModel):
    x_mm: float = 0.0
    y_mm: float = 0.0
    theta_deg: float = 0.0

    def to_se2(self) -> geometry.SE2:
        return geometry.SE2(self.x_mm, self.y_mm, self.theta_deg)


class PluginChoice(StrictModel):
    """The plugin for one role, by entry-point name, and its parameters."""

    plugin: str
    params: dict[str, Any] = {}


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

    surface_z_mm: float = 100.0
    tactile: dict[str, Any] = {}
    contact: dict[str, Any] = {}


class CellConfig(StrictModel):
    """A cell: one plugin per role, the fixed frames, and (for simulation) the perturbation."""

    name: str
    sensor: PluginChoice
    robot: PluginChoice
    estimator: PluginChoice
    logger: PluginChoice
    frames: Frames
    simulation: Simulation | None = None
    loopback: Loopback | None = None
    state_timeout_s: PositiveMm = 30.0

    def content_hash(self) -> str:
        canon = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(canon).hexdigest()


# ------------------------------------------------------------------------------ loading


def _format_errors(path: Path, err: ValidationError) -> str:
    lines = [f"{path}: {err.error_count()} error(s)"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-after"))
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not part of the schema)"
        elif e["type"] == "missing":
            msg = "missing required field"
        elif e["type"] == "literal_error":
            msg = f"expected {e.get('ctx', {}).get('expected', 'one of the allowed values')}"
        elif "type" in e["type"] or e["type"].endswith("_parsing"):
            msg = f"{msg} (got {e.get('input')!r})"
        lines.append(f"  {loc or '<root>'}: {msg}")
    return "\n".join(lines)


def _load_yaml(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RecipeError(f"{path}: cannot read file ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RecipeError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise RecipeError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _load_model(path: str | Path, model: type[StrictModel]) -> Any:
    path = Path(path)
    data = _load_yaml(path)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(_format_errors(path, exc)) from None


def from_text(text: bytes | str, source: str, model: type[StrictModel]) -> Any:
    """Validate YAML text (e.g. a run log's attachment); errors name ``source``."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RecipeError(f"{source}: not valid YAML: {exc}") from exc
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(_format_errors(Path(source), exc)) from None


def load_recipe(path: str | Path) -> ConnectorRecipe:
    """Load and validate a connector recipe; raises :class:`RecipeError`."""
    return _load_model(path, ConnectorRecipe)


def load_cell(path: str | Path) -> CellConfig:
    """Load and validate a cell config; raises :class:`RecipeError`."""
    return _load_model(path, CellConfig)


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
