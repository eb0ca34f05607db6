"""GelSight Mini over OpenCV (``gelsight_mini``): a live camera, or a recorded session.

Every frame goes through the same steps, whatever its source: the vendor's border crop
(``crop_fraction`` of each side, 1/7 by default), resize to 240×320 (INTER_AREA), BGR → RGB.
The background is the mean of the first ``background_frames`` frames with nothing touching.
A capture takes the freshest frame (a live camera drops its buffer). The scale,
``mm_per_pixel``, is the Mini's 0.0634 mm/px at 240×320 unless configured.

A failed read on a live camera reconnects once (the camera may be re-plugged between
cycles); a capture never silently returns an old frame.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
from pydantic import Field

from cell.contracts import PluginContext, TactileFrame, TactileSensor, down
from cell.errors import DeviceError, TactileImageError
from cell.params import FiniteNonNegative, FinitePositive, PluginParams, parse_params
from cell.session import SessionRecorder
from plugins.sensor.frame_sources import CameraSource, FolderSource, FrameSource, open_source

HEIGHT_PX, WIDTH_PX = 240, 320


class GelSightMiniParams(PluginParams):
    """A GelSight Mini over OpenCV; the defaults are the vendor's (gsrobotics)."""

    #: camera index, /dev/videoN, a video file, an image folder, or follow:FOLDER
    source: int | str
    crop_fraction: Annotated[FiniteNonNegative, Field(lt=0.5)] = 1.0 / 7.0  # of each side
    mm_per_pixel: FinitePositive = 0.0634  # at 240×320 after the crop
    fps: FinitePositive = 25.0
    exposure: FinitePositive = 180.0  # V4L2 units, manual
    wb_temperature: FinitePositive = 4500.0  # K, auto white balance off
    background_frames: int = Field(10, ge=1)
    frame_timeout_s: FinitePositive = 2.0
    #: a folder to record every background and touch frame to, one session per connect
    #: (``cell replay`` re-estimates a recorded session); None: nothing is recorded
    record: str | None = None


def crop_and_resize(frame_bgr: np.ndarray, crop_fraction: float) -> np.ndarray:
    """Crop ``crop_fraction`` of each side, resize to 240×320 and convert to RGB uint8."""
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or frame_bgr.dtype != np.uint8:
        raise TactileImageError(
            f"GelSight frame must be (H, W, 3) uint8, got {frame_bgr.shape} {frame_bgr.dtype}"
        )
    h, w = frame_bgr.shape[:2]
    dy, dx = int(round(h * crop_fraction)), int(round(w * crop_fraction))
    core = frame_bgr[dy : h - dy, dx : w - dx]
    if core.shape[:2] != (HEIGHT_PX, WIDTH_PX):
        core = cv2.resize(core, (WIDTH_PX, HEIGHT_PX), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(core[:, :, ::-1])


class GelSightMini(TactileSensor):
    """The real sensor plugin (``gelsight_mini``); params: :class:`GelSightMiniParams`."""

    Params = GelSightMiniParams

    @classmethod
    def frame_scale_mm(cls, params: dict[str, Any]) -> float | None:
        return parse_params("gelsight_mini", GelSightMiniParams, params).mm_per_pixel

    @classmethod
    def frame_size_px(cls, params: dict[str, Any]) -> tuple[int, int] | None:
        return HEIGHT_PX, WIDTH_PX  # every frame is cropped and resized to it

    def __init__(self, params: dict[str, Any], context: PluginContext):
        p = parse_params("gelsight_mini", GelSightMiniParams, params)
        self.source_spec = p.source
        self.crop_fraction = p.crop_fraction
        self.mm_per_pixel = p.mm_per_pixel
        self.fps = p.fps
        self.exposure = p.exposure
        self.wb_temperature = p.wb_temperature
        self.background_frames = p.background_frames
        self.frame_timeout_s = p.frame_timeout_s
        self.source: FrameSource | None = None
        self.recorder = SessionRecorder(Path(p.record), context.recipe.name,
                                        p.mm_per_pixel) if p.record else None  # fmt: skip
        self.reconnects = 0
        self.last_error: str | None = None  # the failure that left the stream down
        self._t0 = time.monotonic()

    # -------------------------------------------------------------------- lifecycle
    def connect(self) -> None:
        self.close()
        self.source = open_source(self.source_spec, self.fps, self.exposure, self.wb_temperature)

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
            self.source = None

    def health(self) -> dict[str, Any]:
        """A live camera that failed is reopened and read once; a followed folder that
        stalled is back as soon as a new frame has arrived; a recording that failed stays
        down (its frames are gone)."""
        if self.last_error is not None and isinstance(self.source, CameraSource):
            try:
                self._read(latest=True)
            except DeviceError:
                pass
        elif (
            self.last_error is not None
            and isinstance(self.source, FolderSource)
            and self.source.follow
            and self.source.has_new_frame()
        ):
            self.last_error = None
        src = self.source
        report: dict[str, Any] = {
            "ok": src is not None and self.last_error is None,
            "device": f"GelSight Mini via OpenCV {cv2.__version__}: {self.source_spec}",
            "frames": src.delivered if src else 0,
            "dropped_frames": src.dropped if src else 0,
            "reconnects": self.reconnects,
            "mm_per_pixel": self.mm_per_pixel,
        }
        if self.last_error is not None:
            report["stream"] = down(str(self.last_error))
        return report

    # ------------------------------------------------------------------------ frames
    def _read(self, latest: bool) -> np.ndarray:
        if self.source is None:
            self.connect()
        assert self.source is not None
        try:
            try:
                raw = (self.source.latest if latest else self.source.read)(self.frame_timeout_s)
            except DeviceError:
                if not isinstance(self.source, CameraSource):
                    raise
                self.reconnects += 1  # a live camera may come back; a recording does not
                self.connect()
                raw = self.source.latest(self.frame_timeout_s)
        except DeviceError as exc:
            self.last_error = str(exc)
            raise
        self.last_error = None
        return crop_and_resize(raw, self.crop_fraction)

    def _frame(self, image: np.ndarray, kind) -> TactileFrame:
        return TactileFrame(image, self.mm_per_pixel, time.monotonic() - self._t0, kind, None)

    def background(self) -> TactileFrame:
        n = self.background_frames
        frames = [self._read(latest=False).astype(np.float64) for _ in range(n)]
        mean = np.clip(np.mean(frames, axis=0) + 0.5, 0, 255).astype(np.uint8)
        if self.recorder is not None:
            self.recorder.write(mean, "background")
        return self._frame(mean, None)

    def capture(self, kind: str) -> TactileFrame:
        if kind not in ("peg", "hole"):
            raise DeviceError(f"gelsight_mini: cannot capture {kind!r}")
        image = self._read(latest=True)
        if self.recorder is not None:
            self.recorder.write(image, kind)
        return self._frame(image, kind)
