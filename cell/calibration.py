"""A sensor calibration's identity: what the weights are, which sensor and ball made them,
the pixel size, how well they did on held-out presses and what frames they covered.

A calibration is two files side by side: the gradient model's weights (``NAME.npz``) and
this identity (``NAME.json``). The cell config names the weights (the touch2insert
estimator's ``calibration`` parameter); the identity travels with them.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from cell.errors import CellError


class CalibrationError(CellError):
    """A calibration that cannot be used (names the file and what is wrong)."""


@dataclass
class CalibrationIdentity:
    """What a calibration is and what it covered (lengths mm, gradients px/px)."""

    model: str
    sensor_serial: str
    created: str  # ISO 8601, UTC
    source: str  # the calibration folder
    mm_per_pixel: float
    ball_diameters_mm: list[float]
    presses_trained: int
    presses_held_out: int
    presses_unsure: list[str]
    train_mae: float | None  # None: not trained here (the shipped weights' identities)
    held_out_mae: float
    #: the ball radius the held-out gradients imply, against the declared one (None: not
    #: measured)
    recovered_radius_ratio: float | None
    #: what the frames looked like (plugins/estimator/domain_gate.domain_statistics)
    frames: dict[str, list[float]] = field(default_factory=dict)
    software: str = ""

    def write(self, weights: Path) -> Path:
        """Write the identity beside ``weights``; returns its path."""
        path = identity_path(weights)
        path.write_text(json.dumps(asdict(self), indent=1) + "\n")
        return path

    def age_days(self, now: dt.datetime | None = None) -> float:
        """Days since the calibration was made."""
        made = dt.datetime.fromisoformat(self.created)
        return ((now or dt.datetime.now(dt.UTC)) - made).total_seconds() / 86400.0


def identity_path(weights: Path) -> Path:
    """Where a calibration's identity lives: beside its weights, ``.json`` for ``.npz``."""
    return Path(weights).with_suffix(".json")


def read_identity(weights: Path) -> CalibrationIdentity:
    """The identity beside ``weights``; an error naming the file when it is missing or
    malformed (a calibration without its identity cannot be told from another)."""
    path = identity_path(weights)
    if not path.is_file():
        raise CalibrationError(f"{path}: no calibration identity beside {Path(weights).name}")
    try:
        doc: Any = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not JSON ({exc})") from exc
    names = {f.name for f in fields(CalibrationIdentity)}
    if not isinstance(doc, dict) or not names >= set(doc) or "model" not in doc:
        raise CalibrationError(f"{path}: not a calibration identity (fields: {sorted(names)})")
    try:
        identity = CalibrationIdentity(**doc)
        dt.datetime.fromisoformat(identity.created)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}: {exc}") from exc
    if not (isinstance(identity.mm_per_pixel, float) and math.isfinite(identity.mm_per_pixel)
            and 0.005 <= identity.mm_per_pixel <= 0.5):  # fmt: skip
        raise CalibrationError(f"{path}: mm_per_pixel {identity.mm_per_pixel!r} is not a scale")
    return identity
