"""A recorded sensor session, written and read side by side: every no-contact and touch
frame a camera plugin took, in order, as lossless PNG files, so ``cell replay`` can estimate
them again (with another estimator or calibration) long after the cell ran.

Layout: ``RECORD/session-<UTC time>/session.json`` (recipe name, mm per pixel) and
``NNNNNN-<kind>.png`` per frame, ``kind`` one of ``background``, ``peg``, ``hole`` (RGB
frames, stored BGR as OpenCV writes). A replay pairs each hole frame with the last peg and
background frames before it: a re-touch's hole frames share the cycle's peg touch.
"""

from __future__ import annotations

import datetime as dt
import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cell.errors import CellError

SESSION_FILE = "session.json"
KINDS = ("background", "peg", "hole")
_FRAME = re.compile(r"^(\d{6})-(background|peg|hole)\.png$")


class SessionError(CellError):
    """A session folder that cannot be read (names the file and the fault)."""


class SessionRecorder:
    """Writes one session's frames (a folder per recorder, made on the first frame)."""

    def __init__(self, root: Path, recipe: str, mm_per_pixel: float):
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        self.folder = Path(root) / f"session-{stamp}"
        self.meta = {"recipe": recipe, "mm_per_pixel": mm_per_pixel, "started": stamp}
        self.count = 0

    def write(self, image_rgb: np.ndarray, kind: str) -> Path:
        if kind not in KINDS:
            raise SessionError(f"a session records {', '.join(KINDS)} frames, not {kind!r}")
        if self.count == 0:
            self.folder.mkdir(parents=True, exist_ok=True)
            (self.folder / SESSION_FILE).write_text(json.dumps(self.meta, indent=1) + "\n")
        path = self.folder / f"{self.count:06d}-{kind}.png"
        if not cv2.imwrite(str(path), np.ascontiguousarray(image_rgb[:, :, ::-1])):
            raise SessionError(f"{path}: could not be written")
        self.count += 1
        return path


@dataclass(frozen=True)
class RecordedTouch:
    """One hole frame of a session with the peg and background frames it is paired with."""

    hole: Path
    peg: Path
    background: Path


def is_session(folder: Path) -> bool:
    return (Path(folder) / SESSION_FILE).is_file()


def read_session(folder: Path) -> tuple[dict, list[RecordedTouch]]:
    """The session's metadata and its touches in order; an error names what is missing."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / SESSION_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SessionError(f"{folder / SESSION_FILE}: not a session file ({exc})") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("mm_per_pixel"), float):
        raise SessionError(f"{folder / SESSION_FILE}: needs recipe and mm_per_pixel")
    frames = sorted((int(m[1]), m[2], folder / m[0]) for f in folder.iterdir()
                    if (m := _FRAME.match(f.name)))  # fmt: skip
    last: dict[str, Path] = {}
    touches = []
    for _, kind, path in frames:
        if kind == "hole":
            if "peg" not in last or "background" not in last:
                raise SessionError(f"{path}: a hole frame with no peg or background before it")
            touches.append(RecordedTouch(path, last["peg"], last["background"]))
        else:
            last[kind] = path
    return meta, touches
