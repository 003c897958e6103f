"""Writer -> reader round trips, crash and truncation recovery, disk full, export, plain-mcap readability."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bighand_capture.cli.main import main as cli_main
from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import (
    CODECS,
    DepthCodecError,
    DepthEncoder,
    decode_depth,
)
from bighand_capture.recording.export import export_file, read_annotation_file
from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.reader import (
    DepthEvent,
    RecordingReader,
    TrackerCommandSent,
    TrackerRead,
    scan_records,
)
from bighand_capture.recording.recover import recover_file
from bighand_capture.recording.writer import (
    DiskSpaceError,
    RecordingWriter,
    SessionInfo,
    WriterConfig,
)

sys.path.insert(0, str(Path(__file__).parent))
from helpers import FRAME_NS, OFFSET_NS, make_frame, write_session

HERE = Path(__file__).parent


# ------------------------------------------------------------------------------------------ codecs
@pytest.mark.parametrize("codec", CODECS)
def test_depth_codecs_round_trip_exactly(codec: str) -> None:
    rng = np.random.default_rng(1)
    enc = DepthEncoder(codec)
    images = [
        rng.integers(0, 65536, (31, 17)).astype(
            np.uint16
        ),  # worst case: random full range
        np.zeros((8, 8), np.uint16),
        np.full((3, 5), 65535, np.uint16),
        np.where(
            rng.random((48, 64)) < 0.3, 0, rng.integers(800, 900, (48, 64))
        ).astype(np.uint16),
    ]
    for img in images:
        back = decode_depth(enc.encode(img), codec, img.shape[1], img.shape[0])
        assert back.dtype == np.uint16 and np.array_equal(back, img)


def _rvl_reference(img: np.ndarray) -> bytes:
    """RVL exactly as docs/FORMAT.md states it, in plain Python (slow, for small images)."""
    nibbles: list[int] = []

    def vle(u: int) -> None:
        while True:
            x, u = u & 7, u >> 3
            nibbles.append(x | (8 if u else 0))
            if not u:
                return

    flat = [int(v) for v in img.ravel()]
    i, prev = 0, 0
    while i < len(flat):
        j = i
        while j < len(flat) and flat[j] == 0:
            j += 1
        k = j
        while k < len(flat) and flat[k] != 0:
            k += 1
        vle(j - i)
        vle(k - j)
        for v in flat[j:k]:
            d = v - prev
            prev = v
            vle((d << 1) ^ (d >> 31) if d >= 0 else ((-d) << 1) - 1)
        i = k
    if len(nibbles) % 2:
        nibbles.append(0)
    return bytes((a << 4) | b for a, b in zip(nibbles[0::2], nibbles[1::2]))


def test_rvl_stream_is_exactly_the_documented_format() -> None:
    rng = np.random.default_rng(7)
    enc = DepthEncoder("rvl")
    for shape in [(1, 1), (5, 7), (31, 17), (48, 64)]:
        for zero_fraction in (0.0, 0.3, 1.0):
            img = rng.integers(1, 65536, shape)
            img = np.where(rng.random(shape) < zero_fraction, 0, img)
            img[0, 0] = 65535 if zero_fraction < 1 else 0  # large first delta
            img = img.astype(np.uint16)
            assert enc.encode(img) == _rvl_reference(img)
    smooth = (2000 + np.cumsum(rng.integers(-3, 4, (40, 50)), axis=1)).astype(np.uint16)
    assert enc.encode(smooth) == _rvl_reference(smooth)


@pytest.mark.parametrize("codec", ["rvl", "delta-zstd", "raw"])
def test_truncated_depth_payload_is_an_error_not_garbage(codec: str) -> None:
    img = np.random.default_rng(2).integers(1, 5000, (16, 16)).astype(np.uint16)
    data = DepthEncoder(codec).encode(img)
    with pytest.raises(DepthCodecError):
        decode_depth(data[: len(data) // 2], codec, 16, 16)


def test_committed_proto_file_matches_spec() -> None:
    committed = (Path(proto.__file__).parent / "bighand_recording.proto").read_text()
    assert committed == proto.proto_text() + "\n", (
        "run python -m bighand_capture.recording.proto.write_proto"
    )


# ------------------------------------------------------------------------------------------ round trip
@pytest.mark.parametrize(
    "codec,compression", [("rvl", "lz4"), ("delta-zstd", "zstd"), ("raw", "none")]
)
def test_round_trip_every_channel(tmp_path: Path, codec: str, compression: str) -> None:
    path = tmp_path / "s.mcap"
    w, put = write_session(path, depth_codec=codec, chunk_compression=compression)
    assert not w.stats.dropped and w.stats.stop_reason == ""
    reader = RecordingReader(path)

    frames = list(reader.iter_annotated_frames(include_rejected=True))
    assert reader.problems() == []
    assert [f.annotation.depth_sequence for f in frames] == [
        a.depth_sequence for a in put["annotations"]
    ]
    for fr, src, ann in zip(frames, put["frames"], put["annotations"]):
        assert (
            np.array_equal(fr.depth, src.depth)
            and fr.depth_scale_m == src.depth_scale_m
        )
        assert fr.log_time_ns == src.host_ns + OFFSET_NS
        got = fr.annotation
        assert (got.sync_class, got.sync_reason, got.frame_capture_ns) == (
            ann.sync_class,
            ann.sync_reason,
            ann.frame_capture_ns,
        )
        for name in (
            "sensor_gap_ns",
            "joints_camera_mm",
            "uv_px",
            "angles_deg",
            "joint_valid",
        ):
            a, b = getattr(got, name), getattr(ann, name)
            assert (a is None and b is None) or np.array_equal(a, np.asarray(b)), name
        assert got.joint_reason == ann.joint_reason
        assert np.array_equal(got.residuals_mm, ann.residuals_mm)
        assert got.timing_locked == ann.timing_locked

    events = list(reader.iter_raw())
    reads = [
        (e.unit, e.data, e.arrival_ns) for e in events if isinstance(e, TrackerRead)
    ]
    assert sorted(reads, key=lambda r: r[2]) == sorted(put["raw"], key=lambda r: r[2])
    assert [
        (e.unit, e.data, e.sent_ns) for e in events if isinstance(e, TrackerCommandSent)
    ] == put["commands"]
    depth_events = [e for e in events if isinstance(e, DepthEvent)]
    times = [
        getattr(e, "arrival_ns", None) or getattr(e, "sent_ns", None) or e.capture_ns
        for e in events
    ]
    assert times == sorted(times), "raw events come in capture-time order"
    for ev, src in zip(depth_events, put["frames"]):
        f = ev.frame
        assert np.array_equal(f.depth, src.depth)
        for name in (
            "sequence",
            "host_ns",
            "device_time_ns",
            "domain",
            "flags",
            "dropped_before",
            "pixel_format",
            "width",
            "height",
            "metadata",
        ):
            assert getattr(f, name) == getattr(src, name), name

    samples = [m for _t, _l, m, _p in reader.iter_messages([S.TOPIC_TRACKER_SAMPLES])]
    units = [u for m in samples for u in m.unit]
    assert units == [r.unit for r in put["records"]]
    pos = np.concatenate([np.asarray(m.position_mm).reshape(-1, 3) for m in samples])
    want = np.array(
        [r.position_mm if r.position_mm else (np.nan,) * 3 for r in put["records"]]
    )
    assert np.array_equal(pos, want, equal_nan=True)
    assert [q for m in samples for q in m.quality] == [
        -1 if r.quality is None else r.quality for r in put["records"]
    ]
    assert [f for m in samples for f in m.flags] == [
        int(r.flags) for r in put["records"]
    ]
    assert len(samples) < len(put["records"]) / 5, "tracker samples are batched"

    assert reader.metadata["session"]["subject"] == "s01"
    assert reader.metadata["session"]["realtime_offset_ns"] == str(OFFSET_NS)
    assert reader.attachments == {"hand.json": b'{"shape": 1}'}
    topics = {t for t, *_ in reader.iter_messages()}
    expected = {
        S.TOPIC_CALIBRATION,
        S.TOPIC_TF,
        S.TOPIC_ANNOTATION,
        S.TOPIC_SKELETON,
        S.TOPIC_STATUS,
        S.TOPIC_LOG,
        S.TOPIC_MARKERS,
        S.TOPIC_TRACKER_SAMPLES,
        S.TOPIC_DEPTH_META,
        "/tracker/unit0/raw",
        "/tracker/unit1/raw",
        "/tracker/unit0/commands",
    }
    expected |= (
        {S.TOPIC_DEPTH}
        if codec == "raw"
        else {
            S.TOPIC_DEPTH_COMPRESSED,
            S.TOPIC_DEPTH_PREVIEW,
            S.TOPIC_DEPTH_PREVIEW_CALIBRATION,
        }
    )
    assert topics == expected


def test_plain_mcap_reader_opens_files_without_project_code(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    w, _ = write_session(path)
    # run in a fresh interpreter that imports only mcap + mcap_protobuf: the schemas are self-contained
    code = (
        "import sys\n"
        "from mcap.reader import make_reader\n"
        "from mcap_protobuf.decoder import DecoderFactory\n"
        "r = make_reader(open(sys.argv[1], 'rb'), decoder_factories=[DecoderFactory()])\n"
        "n = 0\n"
        "for schema, channel, message, decoded in r.iter_decoded_messages():\n"
        "    n += 1\n"
        "    assert decoded.ByteSize() >= 0\n"
        "assert not [m for m in sys.modules if m.split('.')[0] in ('bighand_capture', 'drivers')]\n"
        "print(n, sum(r.get_summary().statistics.channel_message_counts.values()))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)],
        capture_output=True,
        text=True,
        check=True,
    )
    n_read, n_stat = map(int, out.stdout.split())
    assert n_read == n_stat == sum(w.stats.messages.values())
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.chunk_indexes


def test_rotation_by_size_gives_complete_files_and_one_reading(tmp_path: Path) -> None:
    path = tmp_path / "rot.mcap"
    w, put = write_session(
        path, n_frames=40, rotate_size_bytes=20_000, chunk_max_bytes=8_000
    )
    assert len(w.stats.files) >= 3
    assert w.stats.files[1].name == "rot.0001.mcap"
    for f in w.stats.files:
        with open(f, "rb") as fh:  # every file has its summary and index
            assert make_reader(fh).get_summary().chunk_indexes
    reader = RecordingReader(path)
    assert reader.paths == w.stats.files
    frames = list(reader.iter_annotated_frames(include_rejected=True))
    assert [f.annotation.depth_sequence for f in frames] == [
        a.depth_sequence for a in put["annotations"]
    ]
    assert all(i.ok for i in reader.integrity)
    # latched messages (calibration, static tf) and session metadata are repeated in every file
    for f in w.stats.files[1:]:
        topics = [
            t
            for t, *_ in RecordingReader([f]).iter_messages(
                [S.TOPIC_CALIBRATION, S.TOPIC_DEPTH_PREVIEW_CALIBRATION, S.TOPIC_TF]
            )
        ]
        assert sorted(topics) == sorted(
            [S.TOPIC_CALIBRATION, S.TOPIC_DEPTH_PREVIEW_CALIBRATION, S.TOPIC_TF]
        )


def test_rotation_by_duration(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    w, _ = write_session(path, n_frames=30, rotate_duration_s=0.2)
    assert len(w.stats.files) == 3  # 30 frames x 16.7 ms = 0.5 s
    markers = [
        m.kind
        for _t, _l, m, _p in RecordingReader(path).iter_messages([S.TOPIC_MARKERS])
    ]
    assert markers.count("rotate") == 4


# ------------------------------------------------------------------------------------------ damage
def test_truncation_at_random_offsets_recovers_every_whole_chunk(
    tmp_path: Path,
) -> None:
    path = tmp_path / "full.mcap"
    write_session(path, n_frames=30, chunk_max_bytes=6_000)
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunk_idx = make_reader(f).get_summary().chunk_indexes
    full = {
        (m.channel_id, m.log_time, m.data)
        for m in scan_records(path)
        if type(m).__name__ == "Message"
    }
    rng = np.random.default_rng(1234)
    for cut in sorted(rng.integers(9, len(data), 12).tolist()):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        reader = RecordingReader([cut_path])
        list(reader.iter_annotated_frames())  # never raises on a truncated file
        assert not reader.integrity[0].complete and reader.problems()
        out = tmp_path / f"rec{cut}.mcap"
        report = recover_file(cut_path, out)
        with open(out, "rb") as f:
            r = make_reader(f, decoder_factories=[DecoderFactory()])
            recovered = [(ch.id, m.log_time, m.data) for _s, ch, m in r.iter_messages()]
        whole = sum(
            1
            for ci in chunk_idx
            if ci.chunk_start_offset + ci.chunk_length <= cut
            for _ in [0]
        )
        assert report.source.chunks_ok >= whole
        n_whole = sum(
            n
            for ci, n in zip(chunk_idx, _messages_per_chunk(path))
            if ci.chunk_start_offset + ci.chunk_length <= cut
        )
        assert len(recovered) >= n_whole
        assert sum(report.messages_recovered.values()) == len(recovered)
        # channel ids may be renumbered; compare (log_time, data)
        assert {(t, d) for _c, t, d in recovered} <= {(t, d) for _c, t, d in full}


def _messages_per_chunk(path: Path) -> list[int]:
    from mcap.stream_reader import StreamReader, breakup_chunk

    out = []
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if type(rec).__name__ == "Chunk":
                out.append(
                    sum(1 for r in breakup_chunk(rec) if type(r).__name__ == "Message")
                )
    return out


def test_corrupt_chunk_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    write_session(path, n_frames=30, chunk_max_bytes=6_000, chunk_compression="none")
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length - 100] ^= (
        0xFF  # inside the chunk's records: CRC fails
    )
    path.write_bytes(bytes(data))
    reader = RecordingReader([path])
    list(reader.iter_messages())
    assert reader.integrity[0].chunks_bad == 1 and reader.integrity[0].complete
    assert not reader.integrity[0].ok


WRITER_CHILD = """
import sys, time
sys.path.insert(0, sys.argv[2])
import numpy as np
from helpers import make_frame, make_records, OFFSET_NS
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
def flushed(stats):
    print("durable", stats.durable_messages, flush=True)
w = RecordingWriter(WriterConfig(sys.argv[1], chunk_max_bytes=20_000), SessionInfo(OFFSET_NS), on_chunk_flushed=flushed)
w.start()
rng = np.random.default_rng(0)
k = 0
while True:  # until killed
    w.put_depth(make_frame(rng, k % 50))
    w.put_tracker_records(make_records(k))
    k += 1
    while w.queue_depth > 100:
        time.sleep(0.001)  # producer back-pressure only, not test synchronisation
"""


def test_kill_9_while_writing_then_recover_gets_every_flushed_chunk(
    tmp_path: Path,
) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_CHILD, str(path), str(HERE)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        durable = 0
        for (
            line
        ) in proc.stdout:  # wait until a known number of messages reached the kernel
            durable = int(line.split()[1])
            if durable >= 300:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    assert durable >= 300
    report = recover_file(path, tmp_path / "recovered.mcap")
    assert sum(report.messages_recovered.values()) >= durable
    assert not report.source.complete
    with open(tmp_path / "recovered.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count >= durable


class FailingFile:
    """A file object whose disk fills up after ``limit`` bytes (ENOSPC), like a full filesystem."""

    def __init__(self, path: Path, limit: int) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - a file object, closed by the writer
        self.limit = limit
        self.written = 0

    def write(self, b: bytes) -> int:
        room = self.limit - self.written
        if len(b) > room:
            self._f.write(bytes(b[: max(room, 0)]))
            self.written = self.limit
            raise OSError(errno.ENOSPC, "No space left on device")
        self.written += len(b)
        return self._f.write(b)

    def flush(self) -> None:
        self._f.flush()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


def test_disk_full_stops_with_reason_and_file_stays_recoverable(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    durable_at = []
    w = RecordingWriter(
        WriterConfig(path, chunk_max_bytes=5_000),
        SessionInfo(OFFSET_NS),
        open_file=lambda p: FailingFile(p, 40_000),
        on_chunk_flushed=lambda s: durable_at.append(s.durable_messages),
    )
    w.start()
    rng = np.random.default_rng(3)
    for k in range(60):
        w.put_depth(make_frame(rng, k))
    stats = w.close()
    assert "No space left" in stats.stop_reason
    assert sum(v for k, v in stats.dropped.items() if k.endswith("after_stop")) > 0
    report = recover_file(path, tmp_path / "rec.mcap")
    assert durable_at and sum(report.messages_recovered.values()) >= durable_at[-1]


def test_a_start_on_a_full_disk_is_refused_even_with_no_minimum(tmp_path: Path) -> None:
    """min_free_disk_mb = 0 still needs room for the file's start and one chunk; nothing is left behind."""
    path = tmp_path / "zero.mcap"
    w = RecordingWriter(WriterConfig(path, min_free_bytes=0, chunk_max_bytes=1 << 20), SessionInfo(0),
                        disk_free_bytes=lambda d: 512 * 1024)
    with pytest.raises(DiskSpaceError, match="first chunk") as err:
        w.start()
    assert "min_free_disk_mb" in str(err.value)
    assert not path.exists()
    ok = RecordingWriter(WriterConfig(tmp_path / "ok.mcap", min_free_bytes=0, chunk_max_bytes=1 << 20),
                         SessionInfo(OFFSET_NS), disk_free_bytes=lambda d: w.start_bytes() + 1)
    ok.start()
    assert ok.close().stop_reason == ""


def test_a_start_that_cannot_be_written_raises_and_leaves_no_file(tmp_path: Path) -> None:
    """The disk reports room but the first write fails (ENOSPC): the start says so, no 0-byte file stays."""
    path = tmp_path / "enospc.mcap"
    w = RecordingWriter(WriterConfig(path, min_free_bytes=0), SessionInfo(OFFSET_NS),
                        open_file=lambda p: FailingFile(p, 0))
    with pytest.raises(OSError, match="not starting the recording: cannot write") as err:
        w.start()
    assert err.value.errno == errno.ENOSPC
    assert not path.exists()


def test_free_disk_check_before_and_during_recording(tmp_path: Path) -> None:
    low = lambda d: 1_000
    with pytest.raises(DiskSpaceError, match="free"):
        RecordingWriter(
            WriterConfig(tmp_path / "a.mcap"), SessionInfo(0), disk_free_bytes=low
        ).start()
    calls = {"n": 0}

    def shrinking(d: Path) -> int:
        calls["n"] += 1
        return 10**12 if calls["n"] < 3 else 1_000

    w = RecordingWriter(
        WriterConfig(tmp_path / "b.mcap", disk_check_interval_s=0.0),
        SessionInfo(OFFSET_NS),
        disk_free_bytes=shrinking,
    )
    w.start()
    rng = np.random.default_rng(4)
    for k in range(20):
        w.put_depth(make_frame(rng, k))
    stats = w.close()
    assert "GB free" in stats.stop_reason
    reader = RecordingReader([tmp_path / "b.mcap"])
    msgs = list(reader.iter_messages([S.TOPIC_LOG, S.TOPIC_MARKERS]))
    assert reader.integrity[0].ok, "stopped cleanly: summary and index written"
    assert any(t == S.TOPIC_MARKERS and m.kind == "disk_low" for t, _l, m, _p in msgs)


def test_queue_overflow_is_counted_not_silent(tmp_path: Path) -> None:
    w = RecordingWriter(
        WriterConfig(tmp_path / "q.mcap", queue_max_items=2), SessionInfo(0)
    )
    # not started: nothing drains the queue
    rng = np.random.default_rng(5)
    results = [w.put_depth(make_frame(rng, k)) for k in range(5)]
    assert results == [True, True, False, False, False]
    assert w.stats.dropped["depth:queue_full"] == 3


# ------------------------------------------------------------------------------------------ export + CLI
def test_export_matches_annotations_and_resumes(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    _, put = write_session(path, n_frames=15)
    res = export_file(path, tmp_path / "out")
    import cv2

    wanted = [a for a in put["annotations"] if a.annotated and a.joint_valid.all()]
    assert res.frames == len(wanted) > 0
    assert res.timing_unlocked == sum(not a.timing_locked for a in wanted) > 0
    assert res.folder == tmp_path / "out" / "s01" / "t" / "e"
    done = json.loads((res.folder / ".complete").read_text())
    assert done["timing_unlocked"] == res.timing_unlocked
    assert done["source"]["path"] == str(path.resolve())
    ann = read_annotation_file(res.folder / "annotation.txt")
    assert list(ann) == [f"image_D{i:08d}.png" for i in range(1, len(wanted) + 1)]
    frames = {f.sequence: f for f in put["frames"]}
    for (name, joints), a in zip(ann.items(), wanted):
        assert np.allclose(joints, a.joints_camera_mm, atol=1e-4)
        img = cv2.imread(str(res.folder / name), cv2.IMREAD_UNCHANGED)
        src = frames[a.depth_sequence]
        assert img.dtype == np.uint16
        assert np.array_equal(img, np.rint(src.depth * 0.125).astype(np.uint16))
    assert (res.folder / "intrinsics.txt").read_text().split() == [
        "50.0",
        "50.0",
        "32.0",
        "24.0",
        "64",
        "48",
    ]
    again = export_file(path, tmp_path / "out")
    assert again.skipped_existing


def test_cli_inspect_recover_export(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.mcap"
    write_session(path, n_frames=10)
    assert cli_main(["inspect", str(path), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["frames"]["by_sync_class"] == {"paired": 8, "rejected": 2}
    assert rep["frames"]["timing_unlocked"] == 6  # frames 0-5 (helpers.TIMING_LOCKED_FROM_FRAME)
    assert rep["frames"]["rejected_by_reason"] == {"tracker_gap": 2}
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) - 200])
    assert cli_main(["inspect", str(tmp_path / "cut.mcap")]) == 1
    assert "INCOMPLETE" in capsys.readouterr().out
    assert (
        cli_main(
            ["recover", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "fixed.mcap")]
        )
        == 0
    )
    assert cli_main(["inspect", str(tmp_path / "fixed.mcap")]) == 0
    assert (
        cli_main(["export", str(path), "-o", str(tmp_path / "ds"), "--jobs", "1"]) == 0
    )
    assert (tmp_path / "ds" / "s01" / "t" / "c" / ".complete").exists()
    assert (
        cli_main(
            ["recover", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "x.mcap")]
        )
        == 2
    )


def test_skeleton_scene_matches_annotation(tmp_path: Path) -> None:
    path = tmp_path / "sk.mcap"
    _, put = write_session(path, n_frames=6)
    scenes = [
        m for _t, _l, m, _p in RecordingReader(path).iter_messages([S.TOPIC_SKELETON])
    ]
    annotated = [a for a in put["annotations"] if a.annotated]
    assert len(scenes) == len(annotated)
    from bighand_capture.recording.annotation import BONES

    for scene, ann in zip(scenes, annotated):
        ent = scene.entities[0]
        assert ent.frame_id == S.CAMERA_FRAME_ID
        spheres = np.array(
            [
                [s.pose.position.x, s.pose.position.y, s.pose.position.z]
                for s in ent.spheres
            ]
        )
        assert np.allclose(spheres * 1000.0, ann.joints_camera_mm)
        reds = [j for j, s in enumerate(ent.spheres) if s.color.r > 0.5]
        assert reds == [j for j, v in enumerate(ann.joint_valid) if not v]
        pts = (
            np.array([[p.x, p.y, p.z] for p in ent.lines[0].points]).reshape(-1, 2, 3)
            * 1000.0
        )
        want = np.array(
            [[ann.joints_camera_mm[a], ann.joints_camera_mm[b]] for a, b in BONES]
        )
        assert np.allclose(pts, want)


def test_preview_is_depth_in_mm_and_foxglove_encoded(tmp_path: Path) -> None:
    path = tmp_path / "pv.mcap"
    _, put = write_session(path, n_frames=9)
    previews = [
        m
        for _t, _l, m, _p in RecordingReader(path).iter_messages(
            [S.TOPIC_DEPTH_PREVIEW]
        )
    ]
    assert len(previews) == 3  # frames 0, 4, 8
    for msg, src in zip(previews, put["frames"][::4]):
        assert msg.encoding == "16UC1" and msg.step == 2 * msg.width
        img = np.frombuffer(msg.data, np.uint16).reshape(msg.height, msg.width)
        assert np.array_equal(img, (src.depth[::4, ::4] * 0.125).astype(np.uint16))


def test_preview_calibration_matches_the_preview_images(tmp_path: Path) -> None:
    """The image panel overlays the skeleton on /camera/depth/preview with this calibration: it must
    have the preview's size, its frame_id and the intrinsics scaled by the preview step."""
    path = tmp_path / "pc.mcap"
    write_session(path, n_frames=5)
    reader = RecordingReader(path)
    ((full_log_time, full),) = [
        (log, m) for _t, log, m, _p in reader.iter_messages([S.TOPIC_CALIBRATION])
    ]
    (small,) = [
        (log, m)
        for _t, log, m, _p in reader.iter_messages([S.TOPIC_DEPTH_PREVIEW_CALIBRATION])
    ]
    preview = next(m for _t, _l, m, _p in reader.iter_messages([S.TOPIC_DEPTH_PREVIEW]))
    log_time, cal = small
    assert log_time == full_log_time
    assert (cal.width, cal.height) == (preview.width, preview.height) == (16, 12)
    assert cal.frame_id == preview.frame_id
    assert list(cal.K) == [12.5, 0, 8, 0, 12.5, 6, 0, 0, 1]
    assert list(cal.P) == [12.5, 0, 8, 0, 0, 12.5, 6, 0, 0, 0, 1, 0]
    assert list(cal.D) == list(full.D) and list(cal.R) == list(full.R)
    assert cal.distortion_model == full.distortion_model
    assert cal.timestamp == full.timestamp
    # a joint at full-size pixel (u, v) lands on preview pixel (u / 4, v / 4)
    x, y, z = 0.1, -0.05, 0.5
    u, v = full.K[0] * x / z + full.K[2], full.K[4] * y / z + full.K[5]
    assert np.allclose(
        [cal.K[0] * x / z + cal.K[2], cal.K[4] * y / z + cal.K[5]], [u / 4, v / 4]
    )


def test_no_preview_calibration_without_a_preview(tmp_path: Path) -> None:
    for name, config in (
        ("raw", {"depth_codec": "raw"}),
        ("off", {"preview_every_n": 0}),
    ):
        path = tmp_path / f"{name}.mcap"
        write_session(path, n_frames=3, **config)
        topics = {t for t, *_ in RecordingReader(path).iter_messages()}
        assert S.TOPIC_CALIBRATION in topics
        assert S.TOPIC_DEPTH_PREVIEW_CALIBRATION not in topics


def test_read_session_gives_back_the_session_info(tmp_path: Path) -> None:
    path = tmp_path / "ss.mcap"
    w, _ = write_session(path, n_frames=3)
    got = RecordingReader(path).read_session()
    assert got == w.session


def test_fsync_and_out_of_order_times_are_flagged(tmp_path: Path) -> None:
    path = tmp_path / "fs.mcap"
    w = RecordingWriter(
        WriterConfig(path, fsync_interval_s=0.0, chunk_max_bytes=1),
        SessionInfo(OFFSET_NS),
    )
    w.start()
    w.put_status(2_000, "recording", {})
    w.put_status(
        1_000, "recording", {}
    )  # earlier than the previous one on the same channel
    stats = w.close()
    assert stats.log_time_regressions == {S.TOPIC_STATUS: 1}
    assert RecordingReader(path).read_session().realtime_offset_ns == OFFSET_NS


def test_put_encoded_copies_messages_verbatim(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    write_session(src, n_frames=4)
    dst = tmp_path / "dst.mcap"
    w = RecordingWriter(WriterConfig(dst), SessionInfo(OFFSET_NS))
    w.start()
    copied = list(
        RecordingReader(src).iter_encoded(
            [S.TOPIC_DEPTH_META, S.TOPIC_DEPTH_COMPRESSED]
        )
    )
    for topic, t, data, _p in copied:
        assert w.put_encoded(topic, t, data)
    with pytest.raises(KeyError, match="/nope"):
        w.put_encoded("/nope", 0, b"")
    w.close()
    again = [(t, lt, d) for t, lt, d, _p in RecordingReader(dst).iter_encoded()]
    assert again == [(t, lt, d) for t, lt, d, _p in copied]


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_cut_chunk_is_salvaged_up_to_the_cut(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "big.mcap"
    one_chunk = {"chunk_max_bytes": 32 << 20, "chunk_max_duration_ms": 1e9}
    write_session(path, n_frames=40, chunk_compression=compression, **one_chunk)
    with open(path, "rb") as f:
        (ci,) = make_reader(f).get_summary().chunk_indexes
    full = {
        (m.log_time, m.data)
        for m in scan_records(path)
        if type(m).__name__ == "Message"
    }
    cut = ci.chunk_start_offset + int(
        ci.chunk_length * 0.8
    )  # the chunk's write was interrupted
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(path.read_bytes()[:cut])
    report = recover_file(cut_path, tmp_path / "rec.mcap")
    assert report.source.truncated_record == "CHUNK"
    assert report.source.salvaged_messages > 0
    with open(tmp_path / "rec.mcap", "rb") as f:
        got = {(m.log_time, m.data) for _s, _c, m in make_reader(f).iter_messages()}
    assert len(got) == report.source.salvaged_messages
    assert got <= full


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    arrays(
        np.uint16,
        st.tuples(st.integers(1, 12), st.integers(1, 12)),
        elements=st.one_of(st.just(0), st.integers(0, 65535), st.integers(990, 1010)),
    ),
)
def test_codecs_round_trip_any_image(img: np.ndarray) -> None:
    for codec in CODECS:
        data = DepthEncoder(codec).encode(img)
        assert np.array_equal(
            decode_depth(data, codec, img.shape[1], img.shape[0]), img
        )
    assert DepthEncoder("rvl").encode(img) == _rvl_reference(img)


def test_rotated_files_span_their_own_data_only(tmp_path: Path) -> None:
    """Issue 14 item 10b: the latched messages repeated at the start of each rotated file are logged at that
    file's start, so inspect's duration of a rotated file is its data's (was: from the session's start)."""
    path = tmp_path / "d.mcap"
    w, _ = write_session(path, n_frames=60, rotate_duration_s=0.2)  # 60 frames x 16.7 ms = 1 s: 5 files
    assert len(w.stats.files) == 5
    latched = {S.TOPIC_CALIBRATION, S.TOPIC_DEPTH_PREVIEW_CALIBRATION, S.TOPIC_TF}
    for f in w.stats.files[1:]:
        report = inspect_recording([f])
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            topics = {cid: ch.topic for cid, ch in reader.get_summary().channels.items()}
            times = [(topics[m.channel_id], m.log_time) for _s, _c, m in reader.iter_messages()]
        data_start = min(t for topic, t in times if topic not in latched)
        assert {topic for topic, _ in times} >= latched  # still repeated in every file
        assert min(t for topic, t in times if topic in latched) >= data_start
        assert report["start_time_ns"] == data_start
        assert report["duration_s"] < 0.2 + 2 * FRAME_NS / 1e9  # one rotation interval (and the frame past it)
