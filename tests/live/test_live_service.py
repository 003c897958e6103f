"""The live view end to end: a Foxglove WebSocket protocol client against a running service.

The service runs in process on the mock devices playing fixtures/demo/session.mcap (realtime pace, looped,
so the stream goes on while the client looks); the client (tests/live/fgclient.py) speaks the wire
protocol itself. The truth for the depth pixels is the session file the mock camera plays, not the
service's encoder. Only loopback addresses; port 0 takes a free port.
"""

from __future__ import annotations

import errno
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="websockets (dev extra) is not installed")

from websockets.exceptions import ConnectionClosed  # noqa: E402

from bighand_capture.live.server import TOPICS, LiveUnavailable  # noqa: E402
from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.recording.codecs import decode_depth  # noqa: E402
from bighand_capture.recording.reader import RecordingReader  # noqa: E402
from bighand_capture.checks.startup import run_checks  # noqa: E402
from bighand_capture.service.config import load_config  # noqa: E402
from bighand_capture.service.factory import Built, build_service  # noqa: E402
from tests.e2e.conftest import DEMO, demo_config_text, wait_for  # noqa: E402
from tests.live.fgclient import FoxgloveClient  # noqa: E402

LIVE = "\n[live]\nenabled = true\nhost = \"127.0.0.1\"\nport = 0\n"


class Running:
    """A started service with its main loop (status ticks) on a thread the test owns."""

    def __init__(self, tmp: Path, extra: str = LIVE) -> None:
        path = tmp / "config.toml"
        path.write_text(demo_config_text(tmp, pace="realtime", loop=True) + extra)
        config = load_config(path)
        _, loaded = run_checks(config)
        self.built: Built = build_service(config, loaded.shape, loaded.calibration)
        self.built.service.start()
        self.loop = threading.Thread(target=self.built.service.run_loop, name="test-main-loop")
        self.loop.start()

    @property
    def live(self) -> Any:
        return self.built.pipeline.live

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.live.port}"

    def stop(self) -> None:
        if self.built.service.state != "stopped":
            self.built.service.request_stop("test over")
            self.loop.join(30)
            self.built.service.shutdown()


@pytest.fixture
def running(tmp_path: Path) -> Iterator[Running]:
    r = Running(tmp_path)
    yield r
    r.stop()


def session_depth() -> dict[int, np.ndarray]:
    """The demo session's depth frames by sequence: what the mock camera delivers (the truth)."""
    out = {}
    for _, _, m, _ in RecordingReader(DEMO / "session.mcap").iter_messages([S.TOPIC_DEPTH_COMPRESSED]):
        out[m.sequence] = decode_depth(m.data, m.codec, m.width, m.height)
    return out


def test_client_sees_the_recording_channels_subscribes_and_decodes(running: Running) -> None:
    truth = session_depth()
    shift = running.built.world.camera_sequence_shift or len(truth)  # each loop of the session shifts sequences
    with FoxgloveClient(running.url) as c:
        c.wait_channels(set(TOPICS))
        for topic in TOPICS:  # the recordings' schemas (docs/FORMAT.md)
            assert c.channels[topic]["schemaName"] == S.message_class_for(topic).DESCRIPTOR.full_name
        c.subscribe([S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH_PREVIEW, S.TOPIC_DEPTH, S.TOPIC_SKELETON,
                     S.TOPIC_STATUS, S.TOPIC_CALIBRATION, S.TOPIC_TF])
        got = c.collect({S.TOPIC_DEPTH_COMPRESSED: 5, S.TOPIC_DEPTH_PREVIEW: 2, S.TOPIC_DEPTH: 2,
                         S.TOPIC_SKELETON: 5, S.TOPIC_STATUS: 1, S.TOPIC_CALIBRATION: 1, S.TOPIC_TF: 1})
        full_by_time = {}
        for t, data in got[S.TOPIC_DEPTH_COMPRESSED]:
            m = c.decode(S.TOPIC_DEPTH_COMPRESSED, data)
            assert (m.width, m.height, m.codec, m.frame_id) == (640, 480, "rvl", "camera_depth")
            img = decode_depth(m.data, m.codec, m.width, m.height)
            np.testing.assert_array_equal(img, truth[m.sequence % shift])  # bit-identical to the session
            full_by_time[t] = (img, m.depth_scale_m)
        for _, data in got[S.TOPIC_DEPTH]:  # full resolution as foxglove.RawImage: Foxglove shows it as is
            m = c.decode(S.TOPIC_DEPTH, data)
            assert (m.width, m.height, m.encoding, m.step) == (640, 480, "16UC1", 1280)
            img = np.frombuffer(m.data, "<u2").reshape(480, 640)
            assert any(np.array_equal(img, f) for f in truth.values())
        for t, data in got[S.TOPIC_DEPTH_PREVIEW]:
            m = c.decode(S.TOPIC_DEPTH_PREVIEW, data)
            assert (m.width, m.height, m.encoding) == (160, 120, "16UC1")
            if t in full_by_time:  # the same frame at full resolution: every 4th pixel, in mm
                img, scale_m = full_by_time[t]
                expect = np.minimum(img[::4, ::4].astype(np.float64) * scale_m * 1000.0, 65535).astype(np.uint16)
                np.testing.assert_array_equal(np.frombuffer(m.data, "<u2").reshape(120, 160), expect)
        for _, data in got[S.TOPIC_SKELETON]:
            scene = c.decode(S.TOPIC_SKELETON, data)
            ent = scene.entities[0]
            assert ent.frame_id == "camera_depth" and len(ent.spheres) == 21
            z = [s.pose.position.z for s in ent.spheres]
            assert all(0.1 < v < 2.0 for v in z)  # joints in front of the camera, metres
        status = c.decode(S.TOPIC_STATUS, got[S.TOPIC_STATUS][0][1])
        values = json.loads(status.values_json)
        assert status.state == "running" and {d["name"] for d in values["devices"]} >= {"camera", "tracker0"}
        cal = c.decode(S.TOPIC_CALIBRATION, got[S.TOPIC_CALIBRATION][0][1])
        assert (cal.width, cal.height) == (640, 480) and cal.K[0] > 0
        tf = c.decode(S.TOPIC_TF, got[S.TOPIC_TF][0][1])
        assert tf.transforms[0].parent_frame_id == "camera_depth" and tf.transforms[0].child_frame_id == "tracker"
    st = running.built.pipeline.status()["live"]
    assert st["errors"] == 0 and st["invalid"] == 0


def test_nothing_is_encoded_for_channels_nobody_subscribed(running: Running) -> None:
    cam = running.built.pipeline.camera_thread
    wait_for(lambda: cam.stats.items > 60, what="a second of frames with no client")
    assert running.live.queue.put_count == 0  # no client: the hooks queue nothing
    with FoxgloveClient(running.url) as c:
        c.wait_channels({S.TOPIC_DEPTH_PREVIEW})
        c.subscribe([S.TOPIC_DEPTH_PREVIEW])
        c.collect({S.TOPIC_DEPTH_PREVIEW: 3})
    published = running.live.status()["published"]
    assert published[S.TOPIC_DEPTH_PREVIEW] >= 3
    assert S.TOPIC_DEPTH_COMPRESSED not in published and S.TOPIC_DEPTH not in published
    assert S.TOPIC_SKELETON not in published


def test_a_slow_client_does_not_cost_the_capture_frames(running: Running) -> None:
    """A client subscribed to everything (full-resolution depth: ~600 kB a frame) that stops reading: the
    server drops its oldest messages; the capture loses nothing (every device's and queue's drop counters)."""
    with FoxgloveClient(running.url, max_queue=1) as slow:
        slow.wait_channels(set(TOPICS))
        slow.subscribe(list(TOPICS))
        live = running.live
        start = live.published[S.TOPIC_DEPTH]
        # ~300 full frames (~180 MB) while the client reads nothing: far beyond its socket buffers + backlog
        wait_for(lambda: live.published[S.TOPIC_DEPTH] >= start + 300, what="300 frames sent to a stalled client")
        st = running.built.pipeline.status()
        for d in st["devices"]:
            assert (d["drops"], d["overflow"]) == (0, 0), d
        assert st["queues"]["sync"]["overflow"] == 0
        # the client then reads: the frames it gets skip sequences (its oldest messages were dropped)
        seqs: list[int] = []
        for _ in range(5000):
            m = slow.recv()
            if m is not None and m[0] == S.TOPIC_DEPTH_COMPRESSED:
                seqs.append(slow.decode(m[0], m[2]).sequence)
                if len(seqs) > 1 and seqs[-1] > seqs[-2] + 1:
                    break
        assert len(seqs) > 1 and seqs[-1] > seqs[-2] + 1, "no message was dropped for the stalled client"


def test_service_starts_and_stops_cleanly_with_the_server_on(tmp_path: Path) -> None:
    r = Running(tmp_path)
    try:
        port = r.live.port
        c = FoxgloveClient(r.url)
        c.wait_channels({S.TOPIC_STATUS})
    finally:
        r.stop()
    assert r.built.service.state == "stopped"
    assert not any(t.name == "live" for t in threading.enumerate())
    c.timeout_s = 10.0
    with pytest.raises(ConnectionClosed):  # the server closed the connection (a timeout would fail)
        while True:
            c.recv()
    c.close()
    assert listener_gone(port)  # the port is free again


def listener_gone(port: int, timeout_s: float = 30.0) -> bool:
    """Whether ``port`` can be bound again within ``timeout_s``: foxglove-sdk closes its listener on its
    own runtime after ``stop()`` returns, and the connection the server closed sits in TIME_WAIT on the
    port (SO_REUSEADDR allows that, never a listener still bound). A single bind without it failed this
    test once, in a run of tests/live beside a soak."""
    deadline = time.monotonic() + timeout_s
    while True:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
                return True
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE or time.monotonic() > deadline:
                    raise
        time.sleep(0.02)


def test_live_is_off_unless_enabled(tmp_path: Path) -> None:
    r = Running(tmp_path, extra="")
    try:
        assert r.built.pipeline.live is None and "live" not in r.built.pipeline.status()
    finally:
        r.stop()


def test_an_address_in_use_stops_the_start_with_its_name(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        before = {t.name for t in threading.enumerate()}
        with pytest.raises(LiveUnavailable, match=f"127.0.0.1:{port}"):
            Running(tmp_path, extra=LIVE.replace("port = 0", f"port = {port}"))
        assert not {"sync", "live"} & ({t.name for t in threading.enumerate()} - before)
