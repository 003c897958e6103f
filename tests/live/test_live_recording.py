"""The live view while a recording runs: each frame is encoded once, the live client gets the recording's bytes.

The service runs on the mock devices (tests/live/test_live_service.py's ``Running``); the truth is the MCAP
file the recording wrote, read back after the stop, and the client speaks the wire protocol itself.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="websockets (dev extra) is not installed")

from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.recording.reader import RecordingReader  # noqa: E402
from tests.e2e.conftest import wait_for  # noqa: E402
from tests.live.fgclient import FoxgloveClient  # noqa: E402
from tests.live.test_live_service import Running  # noqa: E402

REUSED = (S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_ANNOTATION, S.TOPIC_SKELETON)


@pytest.fixture
def running(tmp_path: Path) -> Iterator[Running]:
    r = Running(tmp_path)
    yield r
    r.stop()


def recorded(files: list[str], topic: str) -> dict[int, bytes]:
    """The recording's messages on ``topic`` by log time (ns), as written (not re-encoded)."""
    reader = RecordingReader([Path(f) for f in files])
    return {t: bytes(data) for _, t, data, _ in reader.iter_encoded([topic])}


def test_while_recording_the_live_client_gets_the_recordings_bytes_once(running: Running) -> None:
    svc, live = running.built.service, running.live
    with FoxgloveClient(running.url, max_queue=None) as c:
        c.wait_channels(set(REUSED))
        c.subscribe(list(REUSED))
        c.collect({S.TOPIC_DEPTH_COMPRESSED: 3})  # subscribed and flowing before the recording starts
        svc.record_start("s01", "live1", "schemed", force=True)
        wait_for(lambda: live.reused[S.TOPIC_DEPTH_COMPRESSED] >= 60 and live.reused[S.TOPIC_SKELETON] >= 30,
                 what="a second of the recording's own depth and skeletons on the live view")
        summary = running.built.pipeline.stop_recording("test over")
        got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in REUSED}
        files = summary["writer"]["files"]
        truth = {t: recorded(files, t) for t in REUSED}
        matched = Counter[str]()
        while any(matched[t] < 30 for t in REUSED):
            m = c.recv()
            if m is None or m[0] not in got:
                continue
            topic, t, data = m
            got[topic].append((t, data))
            if t in truth[topic]:
                assert data == truth[topic][t], f"{topic} at {t}: live bytes differ from the recording's"
                matched[topic] += 1
        # the same frame from the writer and from the live thread would differ in log time: by sequence
        depth_seqs = [c.decode(S.TOPIC_DEPTH_COMPRESSED, d).sequence for _, d in got[S.TOPIC_DEPTH_COMPRESSED]]
        ann_seqs = [c.decode(S.TOPIC_ANNOTATION, d).depth_sequence for _, d in got[S.TOPIC_ANNOTATION]]
    st = live.status()
    for topic in REUSED:
        assert st["reused"][topic] >= 30, st["reused"]
        times = [t for t, _ in got[topic]]
        assert len(times) == len(set(times)), f"{topic}: a message published twice (encoded twice?)"
    for seqs in (depth_seqs, ann_seqs):
        assert len(seqs) == len(set(seqs)), "a frame reached the client twice (encoded twice)"
    assert st["errors"] == 0 and st["invalid"] == 0


def test_per_client_accounting_in_the_status(running: Running) -> None:
    live = running.live
    with FoxgloveClient(running.url, max_queue=None) as c:
        c.wait_channels({S.TOPIC_DEPTH_PREVIEW, S.TOPIC_STATUS})
        c.subscribe([S.TOPIC_DEPTH_PREVIEW, S.TOPIC_STATUS])
        got = c.collect({S.TOPIC_DEPTH_PREVIEW: 10, S.TOPIC_STATUS: 1})
        wait_for(lambda: len(live.status()["clients"]) == 1, what="the client in the status")
        (entry,) = live.status()["clients"].values()
        assert entry["topics"] == sorted([S.TOPIC_DEPTH_PREVIEW, S.TOPIC_STATUS])
        # offered counts what was handed to the server for it: at least what it received
        assert entry["offered"] >= sum(map(len, got.values()))
    wait_for(lambda: live.status()["clients_gone"] == 1, what="the disconnected client leaving the ledger")
    assert live.status()["clients"] == {} and live.wanted == frozenset()
