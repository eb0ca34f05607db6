"""Each cycle's MCAP file: read back with the mcap reader, every topic decoded and checked."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cell.logs.replay import image_pixels
from cell.runner import Runner
from plugins.logger.schemas import TOPICS
from tests.conftest import CONNECTORS, SIM_CELL


@pytest.fixture(scope="module")
def successful_cycle(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("logs")
    runner = Runner(CONNECTORS / "usb_c.yaml", SIM_CELL, seed=3, log_dir=log_dir)
    result = runner.run_cycle(0)
    runner.close()
    return result


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        protobuf = DecoderFactory()
        messages = {}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoded = protobuf.decoder_for(channel.message_encoding, schema)(message.data)
            messages.setdefault(channel.topic, []).append((schema.name, decoded))
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, attachments, metadata


def test_cycle_log_has_every_topic_with_decoded_content(successful_cycle):
    assert successful_cycle.outcome == "success", successful_cycle.cause
    summary, msgs, attachments, metadata = read_all(successful_cycle.log)
    # a successful cycle never reaches the safe state, so it writes no /cell/safe record
    assert set(msgs) == set(TOPICS) - {"/cell/safe"}, set(TOPICS) ^ set(msgs)
    assert summary.statistics.chunk_count >= len(sum(msgs.values(), []))
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    for topic, schema in TOPICS.items():
        name = schema if isinstance(schema, str) else schema["title"]
        assert {s for s, _ in msgs.get(topic, [(name, None)])} == {name}

    states = [m["dest"] for _, m in msgs["/cell/state"]]
    assert states == [
        "grasp_from_jig",
        "approach",
        "touch",
        "estimate",
        "pre_insert",
        "stiffness_insert",
        "done",
    ]
    for topic in ("/tactile/peg", "/tactile/hole", "/tactile/background"):
        ((_, img),) = msgs[topic]
        assert img.format == "png"
        pixels = image_pixels("foxglove.CompressedImage", img, topic)
        assert pixels.shape == (240, 320, 3) and pixels.std() > 1.0
    ((_, est),) = msgs["/cell/estimate"]
    assert est["confidence"] >= 0.6 and est["oracle"] is False
    assert est["T_sp_sh"]["x_mm"] == pytest.approx(successful_cycle.estimate["x_mm"])
    ((_, cloud),) = msgs["/estimate/hole_points"]
    assert cloud.point_stride == 12 and len(cloud.data) // 12 > 100
    assert len(msgs["/robot/wrench"]) > 10
    fz = [w["fz"] for _, w in msgs["/robot/wrench"]]
    assert max(fz) <= 20.0 and max(fz) > 0
    ((_, outcome),) = msgs["/cell/outcome"]
    assert outcome == {"outcome": "success", "cause": "inserted", "final_state": "done"}
    assert {"ee", "hole_estimate"} <= {tf.child_frame_id for _, tf in msgs["/tf"]}
    assert b"usb_c" in attachments["recipe.yaml"] and b"taxim_sim" in attachments["cell.yaml"]
    run = metadata["run"]
    assert run["seed"] == "3" and run["recipe"] == "usb_c" and len(run["recipe_hash"]) == 64
    assert run["plugin.estimator"].startswith("touch2insert")
    assert run["software"].startswith("touch2insert")


def test_log_is_renamed_from_part_when_finished(successful_cycle):
    from pathlib import Path

    path = Path(successful_cycle.log)
    assert path.suffix == ".mcap" and path.exists()
    assert not path.with_name(path.name + ".part").exists()


def test_a_log_becomes_a_part_only_once_its_opening_is_on_disk(tmp_path, monkeypatch):
    """The opening (header, schemas, metadata, attachments) is written under ``.opening``
    and renamed to ``.part`` once fsynced: a kill before the rename leaves no ``.part`` that
    a log tool would read as a torn log, and a run id with a leftover opening is refused."""
    import os

    from cell.errors import LogError
    from cell.logs.read import read_log
    from plugins.logger.mcap_logger import McapRunLogger

    renames = []
    real_rename = os.rename

    def watched(src, dst):
        renames.append((os.path.getsize(src), os.path.basename(dst)))
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", watched)
    log = McapRunLogger({"log_dir": str(tmp_path)})
    final = log.open_cycle("r1", {"connector": "usb_c"}, {"recipe.yaml": b"name: usb_c\n"})
    ((size, name),) = renames
    assert name == "r1.mcap.part" and size > 0  # renamed with its opening written
    assert not (tmp_path / "r1.mcap.opening").exists()
    part = read_log(tmp_path / "r1.mcap.part")  # readable before any record
    assert part.metadata["run"]["connector"] == "usb_c"
    log.close_cycle()
    assert os.path.exists(final)
    (tmp_path / "r2.mcap.opening").write_bytes(b"")  # a kill while r2 wrote its opening
    with pytest.raises(LogError, match="refusing to overwrite"):
        McapRunLogger({"log_dir": str(tmp_path)}).open_cycle("r2", {}, {})


def test_tactile_images_are_logged_losslessly_as_png_and_raw_images_still_read(rng):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from cell.errors import LogError
    from plugins.logger.mcap_logger import encode_png

    image = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    png = CompressedImage(format="png", data=encode_png(image))
    assert np.array_equal(image_pixels("foxglove.CompressedImage", png, "t"), image)
    raw = RawImage(width=320, height=240, encoding="rgb8", step=960, data=image.tobytes())
    assert np.array_equal(image_pixels("foxglove.RawImage", raw, "t"), image)  # older logs
    with pytest.raises(LogError, match="t: a tactile image is not a readable PNG"):
        image_pixels("foxglove.CompressedImage", CompressedImage(format="png", data=b"x"), "t")
    with pytest.raises(LogError, match="not 320×240 rgb8"):
        image_pixels("foxglove.RawImage", RawImage(width=320, height=240, encoding="rgb8",
                                                   data=b"short"), "t")  # fmt: skip
