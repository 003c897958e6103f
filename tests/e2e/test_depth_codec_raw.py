"""``[recording] depth_codec = "raw"``: the service records full-rate foxglove.RawImage depth (/camera/depth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import CODECS, decode_depth
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.service.config import DEPTH_CODECS
from bighand_capture.control.socket_protocol import ControlClient
from tests.e2e.conftest import DEMO, demo_config_text
from tests.e2e.test_service import play_to_end, start


def test_config_codecs_are_the_writers() -> None:
    assert set(DEPTH_CODECS) == set(CODECS)


def test_raw_depth_codec_records_full_rate_raw_images(tmp_path: Path) -> None:
    text = demo_config_text(tmp_path)
    assert 'compression = "lz4"' in text
    cfg = tmp_path / "config.toml"
    cfg.write_text(text.replace('compression = "lz4"', 'compression = "lz4"\ndepth_codec = "raw"', 1))
    built = start(cfg)
    try:
        with ControlClient(built.service.config.control.socket) as c:
            c.call("record.start", subject="s01", session="raw1", mode="random")
            play_to_end(built)
            stopped = c.call("record.stop")
    finally:
        built.service.shutdown()
    path = Path(stopped["files"][0])
    truth = {m.sequence: decode_depth(m.data, m.codec, m.width, m.height)
             for _, _, m, _ in RecordingReader(DEMO / "session.mcap").iter_messages([S.TOPIC_DEPTH_COMPRESSED])}
    reader = RecordingReader(path)
    images = [m for _, _, m, _ in reader.iter_messages([S.TOPIC_DEPTH])]
    metas = [m for _, _, m, _ in reader.iter_messages([S.TOPIC_DEPTH_META])]
    assert not list(reader.iter_messages([S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH_PREVIEW]))
    assert len(images) == len(metas) == stopped["writer"]["depth_frames"] > 100  # every frame, full rate
    for img, meta in zip(images, metas):
        assert (img.width, img.height, img.encoding, meta.codec) == (640, 480, "16UC1", "raw")
        np.testing.assert_array_equal(np.frombuffer(img.data, "<u2").reshape(480, 640), truth[meta.sequence])
