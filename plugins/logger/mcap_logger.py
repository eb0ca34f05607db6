"""MCAP run log (``mcap``): one file per cycle, readable in the Foxglove app.

Written with the ``mcap`` package, zstd-compressed chunks. Every message is closed into its
own chunk as it is written (``chunk_size=1``), and at every state transition the file is
flushed and fsynced, so a process killed mid-cycle leaves every completed state on disk.
Files are written as ``<run_id>.mcap.part`` and renamed when finished; an interrupted cycle
keeps its ``.part`` file (readable record by record). A log's opening (header, schemas,
channels, metadata, attachments) is written as ``<run_id>.mcap.opening`` and renamed to the
``.part`` once it is fsynced, so every ``.part`` is a readable log: a kill before that leaves
an ``.opening`` file, which holds no record and which no log tool reads. Other files are
never touched.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from pydantic import Field

from cell.contracts import Estimate, PluginContext, RunLogger, TactileFrame, Wrench
from cell.errors import LogError
from cell.geometry import SE2
from cell.logs import topics
from cell.params import PluginParams, parse_params
from plugins.logger.schemas import TOPICS

PROTO_CLASSES = {
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.PointCloud": PointCloud,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.Log": Log,
}
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def _plain(value: Any) -> Any:
    """JSON fallback for numpy scalars."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _sync_dir(folder: Path) -> None:
    """fsync a folder, so a rename in it is durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _ns(stamp_s: float) -> int:
    return max(0, int(round(stamp_s * 1e9)))


def encode_png(image_rgb: np.ndarray) -> bytes:
    """A lossless PNG of an RGB image, filtered but not deflated (level 0): the chunk's zstd
    compresses it, to 0.59 of what zstd makes of the raw pixels, in about 4 ms a frame
    (measured on Taxim renders; deflating as well saves 2 % more for 3× the time)."""
    import cv2

    ok, png = cv2.imencode(".png", np.ascontiguousarray(image_rgb[..., ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, 0])  # fmt: skip
    if not ok:
        raise LogError(f"cannot encode a {image_rgb.shape} image as PNG")
    return png.tobytes()


def _stamp(msg_stamp, stamp_s: float) -> None:
    ns = _ns(stamp_s)
    msg_stamp.seconds, msg_stamp.nanos = divmod(ns, 1_000_000_000)


class McapParams(PluginParams):
    """The runner sets these (from ``cell run --log-dir`` and ``--live``); a cell config
    needs none."""

    log_dir: str = "logs"
    start_ns: int = Field(0, ge=0)  # the run's start, ns since the epoch
    live_host: str = "127.0.0.1"  # the live view's address (loopback unless told)
    live_port: int | None = Field(None, ge=0, le=65535)  # 0: any free port


class McapRunLogger(RunLogger):
    """Writes ``<log_dir>/<run_id>.mcap``; ``log_dir`` is set by the runner."""

    Params = McapParams

    def __init__(self, params: dict[str, Any], context: PluginContext | None = None):
        p = parse_params("mcap logger", McapParams, params)
        self.log_dir = Path(p.log_dir)
        self.live = None
        if p.live_port is not None:
            from plugins.logger.live import live_view

            self.live = live_view(p.live_host, p.live_port)
        self.start_ns = p.start_ns
        self._writer: Writer | None = None
        self._file: BinaryIO | None = None
        self._channels: dict[str, int] = {}
        self._path: Path | None = None
        self._final: Path | None = None
        self._seq = 0

    # ----------------------------------------------------------------- lifecycle
    def open_cycle(
        self, run_id: str, metadata: dict[str, str], attachments: dict[str, bytes]
    ) -> str:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._final = self.log_dir / f"{run_id}.mcap"
        self._path = self.log_dir / f"{run_id}.mcap.part"
        opening = self.log_dir / f"{run_id}.mcap.opening"
        if any(p.exists() for p in (self._final, self._path, opening)):
            raise LogError(f"{self._final}: a log with this run id exists; refusing to overwrite")
        try:
            self._file = open(opening, "xb")  # noqa: SIM115 - closed in close_cycle
        except OSError as exc:
            raise LogError(f"{opening}: cannot create log ({exc.strerror})") from exc
        w = Writer(
            self._file, chunk_size=1, compression=CompressionType.ZSTD, enable_data_crcs=True
        )
        w.start(profile="", library="touch2insert")
        schema_ids: dict[str, int] = {}
        for topic, schema in TOPICS.items():
            if isinstance(schema, dict):
                name, enc, msg_enc = schema["title"], "jsonschema", "json"
                data = json.dumps(schema).encode()
                sid = w.register_schema(name, enc, data)
            else:
                name, enc, msg_enc = schema, "protobuf", "protobuf"
                data = build_file_descriptor_set(PROTO_CLASSES[schema]).SerializeToString()
                if schema not in schema_ids:
                    schema_ids[schema] = w.register_schema(schema, enc, data)
                sid = schema_ids[schema]
            self._channels[topic] = w.register_channel(topic, msg_enc, sid)
            if self.live is not None:
                self.live.add_channel(topic, name, enc, data, msg_enc)
        w.add_metadata("run", {k: str(v) for k, v in metadata.items()})
        for name, data in attachments.items():
            w.add_attachment(self.start_ns, self.start_ns, name, "application/yaml", data)
        self._writer = w
        self._sync()
        try:  # only now a log: its opening is on disk
            os.rename(opening, self._path)
            _sync_dir(self.log_dir)
        except OSError as exc:
            raise LogError(f"{opening}: cannot rename to {self._path.name} ({exc})") from exc
        return str(self._final)

    def _sync(self) -> None:
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())

    def _write(self, topic: str, stamp_s: float, payload: bytes) -> None:
        if self._writer is None:
            raise LogError("log is not open; call open_cycle first")
        t = self.start_ns + _ns(stamp_s)
        self._writer.add_message(self._channels[topic], t, payload, t, sequence=self._seq)
        self._seq += 1
        if self.live is not None:
            self.live.publish(topic, t, payload)

    def _json(self, topic: str, stamp_s: float, obj: dict[str, Any]) -> None:
        self._write(topic, stamp_s, json.dumps(obj, default=_plain).encode())

    # ------------------------------------------------------------------ records
    def state(self, stamp_s, source, dest, trigger) -> None:
        self._json(
            topics.STATE,
            stamp_s,
            {"stamp_s": stamp_s, "source": source, "dest": dest, "trigger": trigger},
        )
        self.event(stamp_s, "info", f"{source} -> {dest} ({trigger})")
        self._sync()

    def event(self, stamp_s, level, message) -> None:
        msg = Log(level=LOG_LEVELS.get(level, 2), message=message, name="cell")
        _stamp(msg.timestamp, self.start_ns / 1e9 + stamp_s)
        self._write(topics.LOG, stamp_s, msg.SerializeToString())

    def frame(self, stamp_s, frame: TactileFrame) -> None:
        topic = {"peg": topics.TACTILE_PEG, "hole": topics.TACTILE_HOLE}.get(
            frame.kind or "", topics.TACTILE_BACKGROUND
        )
        msg = CompressedImage(
            frame_id=f"sensor_{frame.kind or 'background'}",
            format="png",
            data=encode_png(frame.image),
        )
        _stamp(msg.timestamp, self.start_ns / 1e9 + stamp_s)
        self._write(topic, stamp_s, msg.SerializeToString())
        self._json(
            topics.TACTILE_INFO,
            stamp_s,
            {
                "kind": frame.kind or "background",
                "mm_per_pixel": frame.mm_per_pixel,
                "stamp_s": stamp_s,
            },
        )

    def _cloud(self, topic: str, stamp_s: float, points: np.ndarray, frame_id: str) -> None:
        pts = np.asarray(points, np.float32).reshape(-1, 2)
        xyz = np.column_stack([pts, np.zeros(len(pts), np.float32)]) / 1000.0  # Foxglove: metres
        msg = PointCloud(frame_id=frame_id, point_stride=12, data=xyz.astype("<f4").tobytes())
        for i, name in enumerate("xyz"):
            msg.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
        _stamp(msg.timestamp, self.start_ns / 1e9 + stamp_s)
        self._write(topic, stamp_s, msg.SerializeToString())

    def estimate(self, stamp_s, estimate: Estimate, oracle: bool = False) -> None:
        self._json(
            topics.ESTIMATE,
            stamp_s,
            {**estimate.as_dict(), "oracle": oracle},
        )
        moved = estimate.placed_peg_points_mm()
        self._cloud(topics.PEG_POINTS, stamp_s, moved, "sensor_hole")
        self._cloud(topics.HOLE_POINTS, stamp_s, estimate.hole_points_mm, "sensor_hole")

    def pose(self, stamp_s, parent, child, pose: SE2, z_mm: float) -> None:
        msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        _stamp(msg.timestamp, self.start_ns / 1e9 + stamp_s)
        msg.translation.x, msg.translation.y, msg.translation.z = (
            pose.x_mm / 1000.0,
            pose.y_mm / 1000.0,
            z_mm / 1000.0,
        )
        half = np.radians(pose.theta_deg) / 2
        msg.rotation.z, msg.rotation.w = float(np.sin(half)), float(np.cos(half))
        self._write("/tf", stamp_s, msg.SerializeToString())

    def wrench(self, wrench: Wrench) -> None:
        self._json(
            topics.WRENCH,
            wrench.stamp_s,
            {
                "stamp_s": wrench.stamp_s,
                "fx": wrench.fx,
                "fy": wrench.fy,
                "fz": wrench.fz,
                "tx": wrench.tx,
                "ty": wrench.ty,
                "tz": wrench.tz,
                "depth_mm": wrench.depth_mm,
                "depth_cmd_mm": wrench.depth_cmd_mm,
            },
        )

    def data(self, stamp_s: float, topic: str, obj: dict[str, Any]) -> None:
        if topic not in (topics.FRAMES, topics.SIM_TRUTH, topics.SAFE):
            raise LogError(f"no JSON channel {topic!r} in the run log schema")
        self._json(topic, stamp_s, obj)

    def outcome(self, stamp_s, outcome: dict[str, Any]) -> None:
        self._json(topics.OUTCOME, stamp_s, outcome)
        self._sync()

    def close_cycle(self) -> None:
        if self._writer is None:
            return
        try:
            self._writer.finish()
            self._sync()
        finally:
            if self._file is not None:
                self._file.close()
            self._writer, self._file = None, None
        os.replace(self._path, self._final)
        _sync_dir(self.log_dir)
