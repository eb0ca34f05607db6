"""The four plugin contracts (sensor, robot, estimator, logger) and the messages they exchange.

Like python-can's ``BusABC``: one small abstract base per role; concrete plugins live in
``plugins/`` and are found through entry points (see :mod:`cell.registry`).
Units: mm, degrees, newtons, seconds. Images are uint8 RGB, shape (H, W, 3).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cell.errors import TactileImageError
from cell.estop import EStop
from cell.geometry import SE2
from cell.recipe import ConnectorRecipe

PartKind = Literal["peg", "hole"]


@dataclass
class SimTruth:
    """What the tactile simulator rendered (simulation only; never given to real estimators).

    ``gel_height_mm`` is the deformed gel surface (H, W), mm, positive towards the object's
    side = indentation; ``grad_x``/``grad_y`` its gradients, mm per mm (= px per px).
    ``T_s_part`` is the true pose of the touched part in the sensor frame.
    """

    gel_height_mm: np.ndarray
    grad_x: np.ndarray
    grad_y: np.ndarray
    contact_mask: np.ndarray
    T_s_part: SE2


@dataclass
class TactileFrame:
    """One tactile image with its scale; ``kind`` says what was touched (or ``None``)."""

    image: np.ndarray
    mm_per_pixel: float
    stamp_s: float
    kind: PartKind | None = None
    truth: SimTruth | None = None

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3:
            raise TactileImageError(
                f"tactile image must be an (H, W, 3) array, got shape {getattr(img, 'shape', None)}"
            )
        if img.dtype != np.uint8:
            raise TactileImageError(f"tactile image must be uint8, got {img.dtype}")
        if not (0.001 < self.mm_per_pixel < 1.0):
            raise TactileImageError(f"mm_per_pixel {self.mm_per_pixel} is implausible")


@dataclass
class Estimate:
    """The estimator's answer.

    ``T_sp_sh`` maps peg cross-section points in the peg-touch sensor frame onto the hole in
    the hole-touch sensor frame (mm, degrees). ``confidence`` is in [0, 1]; ``ambiguous`` is set
    when a hypothesis that is not a twin of the best under the part's symmetry scores within
    the margin and a measurement where the two disagree cannot tell them apart.
    ``opening_cut_by_view`` is set when the hole's cross-section reaches the edge of the view,
    so part of the opening may lie outside it: the estimate along the cut is the weakest, and
    the cell re-touches centred on the estimated hole before it inserts.
    """

    T_sp_sh: SE2
    confidence: float
    inlier_ratio: float
    margin: float
    ambiguous: bool
    method: str
    elapsed_s: float
    peg_points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    hole_points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    peg_height_mm: np.ndarray | None = None
    hole_height_mm: np.ndarray | None = None
    opening_cut_by_view: bool = False
    #: the turn (deg) from the estimate to its best rival that the part's symmetry does not
    #: allow (None: no rival); an ambiguous estimate could be turned by this much
    rival_turn_deg: float | None = None
    #: the measurement that picked between the estimate and that rival where they disagree,
    #: in [−1, 1] (+1: all for the estimate); None if it was not needed
    evidence: float | None = None
    #: where a re-touch would see what decides an ambiguous estimate (hole-touch sensor
    #: frame, mm, (2,)); None if no re-touch can tell
    retouch_at_mm: np.ndarray | None = None
    #: the estimator's own displacement (mm, at the peg's centre) found at this estimate by
    #: rendering its touch and estimating it again, and taken off ``T_sp_sh``; None if not
    pipeline_shift_mm: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The estimate as logged on ``/cell/estimate`` and replayed (the point clouds and
        heights go to their own topics): pose in mm and degrees, then the decision's figures."""
        return {
            "T_sp_sh": self.T_sp_sh.as_dict(),
            "confidence": self.confidence,
            "inlier_ratio": self.inlier_ratio,
            "margin": self.margin,
            "ambiguous": self.ambiguous,
            "opening_cut_by_view": self.opening_cut_by_view,
            "rival_turn_deg": self.rival_turn_deg,
            "evidence": self.evidence,
            "pipeline_shift_mm": self.pipeline_shift_mm,
            "method": self.method,
            "elapsed_s": self.elapsed_s,
        }

    def placed_peg_points_mm(self) -> np.ndarray:
        """The peg's cross-section where the estimate puts it, in the hole-touch sensor frame
        (N, 2), mm; empty without peg points."""
        if len(self.peg_points_mm) == 0:
            return self.peg_points_mm
        return self.T_sp_sh.apply(self.peg_points_mm)

    def hole_centre_mm(self) -> np.ndarray | None:
        """Where the estimate puts the centre of the peg's cross-section in the hole-touch
        sensor frame (2,), mm: the centre of the whole opening, also of a cut one. None
        without peg points."""
        if len(self.peg_points_mm) == 0:
            return None
        return self.T_sp_sh.apply(self.peg_points_mm.mean(axis=0, keepdims=True))[0]


@dataclass
class Wrench:
    """Force (N) and torque (N·mm) at the wrist, in the end-effector frame, at ``stamp_s``.

    During the insertion, ``depth_mm`` is the measured depth of the peg tip below the hole
    face and ``depth_cmd_mm`` the commanded one (mm, positive into the hole); None outside it.
    """

    stamp_s: float
    fx: float
    fy: float
    fz: float
    tx: float = 0.0
    ty: float = 0.0
    tz: float = 0.0
    depth_mm: float | None = None
    depth_cmd_mm: float | None = None


@dataclass
class InsertionResult:
    """Outcome of a stiffness-controlled insertion."""

    success: bool
    cause: str
    depth_reached_mm: float
    max_force_n: float
    trace: list[Wrench]
    detail: dict[str, Any] = field(default_factory=dict)
    #: the insertion was interrupted by an e-stop request (the robot stopped; see ``cause``)
    stopped_by_estop: bool = False
    #: the controller stopped because the axial force reached the recipe's force limit
    at_force_limit: bool = False


@dataclass
class PluginContext:
    """What a plugin is built with besides its own params."""

    recipe: ConnectorRecipe
    seed: int
    world: Any = None  # cell.world.SimWorld in simulation, None on real hardware
    #: the cell's e-stop latch; robot plugins poll it once per control period while moving
    estop: EStop = field(default_factory=EStop)


#: how a health report marks a device that does not answer: ``{"gripper": "DOWN: why"}``
DOWN = "DOWN: "


def down(why: str) -> str:
    """A health report's value for a device that is down, with the reason."""
    return f"{DOWN}{why}"


def down_devices(report: dict[str, Any]) -> dict[str, str]:
    """The devices a health report marks down, with their reasons."""
    return {
        k: v.removeprefix(DOWN)
        for k, v in report.items()
        if isinstance(v, str) and v.startswith(DOWN)
    }


class Plugin(abc.ABC):
    """Lifecycle shared by every plugin."""

    #: Entry-point name, set by the registry when loaded.
    plugin_name: str = ""

    def connect(self) -> None:  # noqa: B027 - optional hook
        """Open devices; raise :class:`cell.errors.DeviceError` when they do not answer."""

    def warm_up(self) -> None:  # noqa: B027 - optional hook
        """Do the one-time work (compiling, loading, first frames) once connected and before
        the first cycle, so that no state's time budget pays for it."""

    def health(self) -> dict[str, Any]:
        """A short status report (device answered, rates, faults)."""
        return {"ok": True}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release devices; must be safe to call twice."""


class TactileSensor(Plugin):
    """A GelSight-type sensor."""

    @abc.abstractmethod
    def background(self) -> TactileFrame:
        """A no-contact frame (the zero-depth reference)."""

    @abc.abstractmethod
    def capture(self, kind: PartKind) -> TactileFrame:
        """Capture one frame while the sensor is pressed against ``kind``."""

    @classmethod
    def frame_scale_mm(cls, params: dict[str, Any]) -> float | None:
        """The pixel size (mm) of this sensor's frames with ``params``, where it is known
        without connecting (``cell estimate`` gives image files this scale); None if not."""
        return None

    @classmethod
    def frame_size_px(cls, params: dict[str, Any]) -> tuple[int, int] | None:
        """The (height, width) in pixels of this sensor's frames with ``params``: the size at
        which :meth:`frame_scale_mm` holds (an image file of another size is another scale);
        None if not known without connecting."""
        return None


class Robot(Plugin):
    """The arm, its gripper and its wrist force/torque sensor; planar poses plus height.

    Every motion and the insertion poll ``context.estop`` once per ``control_period_s`` and
    stop (raising :class:`cell.errors.EmergencyStop`, or returning an insertion result with
    ``stopped_by_estop``) within one period of a request.
    """

    #: the period (s) at which the plugin commands motion and polls the e-stop
    control_period_s: float = 0.0

    @abc.abstractmethod
    def move_to(self, T_w_ee: SE2, z_mm: float) -> SE2:
        """Move the end effector; returns the reached pose (repeatability noise included)."""

    @abc.abstractmethod
    def pose(self) -> tuple[SE2, float]:
        """Current end-effector pose and height."""

    @abc.abstractmethod
    def grasp(self) -> bool:
        """Close the gripper; True when an object is detected."""

    @abc.abstractmethod
    def release(self) -> None:
        """Open the gripper."""

    @abc.abstractmethod
    def wrench(self) -> Wrench:
        """Current wrist wrench."""

    @abc.abstractmethod
    def stiffness_insert(self, recipe: ConnectorRecipe) -> InsertionResult:
        """Lower the held peg under stiffness control from the pre-insert pose."""

    def stop(self) -> None:  # noqa: B027 - optional hook
        """Stop motion immediately (safe state)."""

    def ready_gripper(self) -> str:
        """Make the empty gripper ready to close, called at the safe height before the
        descent onto the part, where its fingers are free. A gripper fault that its maker
        clears by re-activation (which moves the fingers) is cleared here; returns what was
        done, for the log ("" when nothing was), and raises DeviceError for one it cannot
        clear."""
        return ""


class Estimator(Plugin):
    """Turns a peg frame and a hole frame into the relative pose."""

    #: Oracle estimators set this so every report can label them.
    is_oracle: bool = False

    def prepare(self, background: TactileFrame) -> None:
        """Start on whatever depends only on the no-contact ``background`` frame, as soon as
        it is captured, so that it runs while the robot moves on instead of inside the
        estimate. Optional (the default does nothing); :meth:`estimate` must return the same
        whether or not it was called, and with any background."""

    @abc.abstractmethod
    def estimate(
        self, peg: TactileFrame, hole: TactileFrame, background: TactileFrame | None
    ) -> Estimate:
        """Estimate ``T_sp_sh``; raise :class:`cell.errors.EstimationError` when impossible."""


class RunLogger(Plugin):
    """Writes one log per cycle."""

    @abc.abstractmethod
    def open_cycle(
        self, run_id: str, metadata: dict[str, str], attachments: dict[str, bytes]
    ) -> str:
        """Start a cycle's log; returns its path or URI."""

    @abc.abstractmethod
    def state(self, stamp_s: float, source: str, dest: str, trigger: str) -> None:
        """Record a state transition (and make what was logged so far durable)."""

    @abc.abstractmethod
    def frame(self, stamp_s: float, frame: TactileFrame) -> None: ...

    @abc.abstractmethod
    def estimate(self, stamp_s: float, estimate: Estimate, oracle: bool = False) -> None: ...

    @abc.abstractmethod
    def pose(self, stamp_s: float, parent: str, child: str, pose: SE2, z_mm: float) -> None: ...

    @abc.abstractmethod
    def wrench(self, wrench: Wrench) -> None: ...

    @abc.abstractmethod
    def event(self, stamp_s: float, level: str, message: str) -> None: ...

    @abc.abstractmethod
    def data(self, stamp_s: float, topic: str, obj: dict[str, Any]) -> None:
        """A JSON record on ``/cell/frames`` or ``/sim/truth``."""

    @abc.abstractmethod
    def outcome(self, stamp_s: float, outcome: dict[str, Any]) -> None: ...

    @abc.abstractmethod
    def close_cycle(self) -> None:
        """Finish the log (index, summary); must be safe after any failure."""
