"""V4L2 reader against the uvcvideo-like fake of the syscall layer (open/ioctl/mmap/select)."""

from __future__ import annotations

import pathlib
import struct

import numpy as np
import pytest

from drivers.depth.errors import (
    DeviceBusyError,
    DevicePermissionError,
    DeviceUnpluggedError,
    NoSuchDeviceError,
    ReaderStateError,
    UnsupportedFormatError,
)
from drivers.depth.fake_v4l2 import Burst, FakeCamera, FakeFrame, FakeV4L2, Spurious, Stall, Unplug, frames_from_arrays
from drivers.depth.frame import FrameFlags, TimestampDomain
from drivers.depth.reader import SequenceTracker
from drivers.depth.v4l2 import V4L2DepthReader, parse_uvc_meta, resolve_device, str_to_fourcc

from .conftest import depth_images


def read_all(reader: V4L2DepthReader, n: int, timeout_s: float = 0.5) -> list:
    out = []
    for _ in range(n):
        fr = reader.read(timeout_s)
        assert fr is not None, reader.stats
        out.append(fr)
    return out


def test_streams_pixels_timestamps_sequence(fake: FakeV4L2, sr300: FakeCamera, rng: np.random.Generator) -> None:
    imgs = depth_images(rng, 4)
    ts = [2_000_000_000_000 + i * 16_667_000 for i in range(4)]
    sr300.play(*frames_from_arrays(imgs, ts))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        frames = read_all(r, 4)
        assert r.read(0.1) is None
        assert r.stats.timeouts == 1
    for i, fr in enumerate(frames):
        assert np.array_equal(fr.depth, imgs[i])
        assert fr.depth.dtype == np.uint16 and fr.depth.shape == (480, 640)
        assert fr.device_time_ns == ts[i]
        assert fr.domain is TimestampDomain.V4L2_MONOTONIC
        assert fr.sequence == i
        assert fr.flags == FrameFlags.NONE and fr.dropped_before == 0
        assert fr.pixel_format == "Z16 "
        assert fr.metadata["timestamp_source"] == "soe"
        assert fr.ir is None
    assert r.stats.frames == 4 and r.stats.drops == 0
    assert r.depth_scale_m == pytest.approx(0.000125) and r.depth_scale_source == "model default"


def test_frame_is_a_copy_not_a_view_of_the_mmap(fake: FakeV4L2, sr300: FakeCamera, rng) -> None:
    imgs = depth_images(rng, 2)
    sr300.play(*frames_from_arrays(imgs))
    with V4L2DepthReader("/dev/video0", os_layer=fake, buffer_count=2) as r:
        first = r.read(0.5)
        r.read(0.5)
        # both buffers have been requeued and one refilled; the first frame must not have changed
        sr300.play(FakeFrame(np.zeros((480, 640), np.uint16)))
        r.read(0.5)
    assert np.array_equal(first.depth, imgs[0])
    assert first.depth.flags["OWNDATA"] or first.depth.base is not None and first.depth.base.flags["OWNDATA"]


def test_sequence_gap_is_counted_and_flagged(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 3, 48, 64)
    sr300.formats = {"Z16 ": {(64, 48): [60]}}
    sr300.play(FakeFrame(imgs[0], sequence=10), FakeFrame(imgs[1], sequence=11), FakeFrame(imgs[2], sequence=15))
    with V4L2DepthReader("/dev/video0", width=64, height=48, os_layer=fake) as r:
        a, b, c = read_all(r, 3)
    assert (a.sequence, b.sequence, c.sequence) == (10, 11, 15)
    assert c.flags & FrameFlags.DROPPED_BEFORE and c.dropped_before == 3
    assert not b.flags & FrameFlags.DROPPED_BEFORE
    assert r.stats.drops == 3


def test_kernel_drops_when_buffers_run_out(fake, sr300, rng) -> None:
    """A stalled reader: 5 frames arrive with 2 buffers -> 3 lost in the kernel, seen as a sequence gap."""
    imgs = depth_images(rng, 6, 48, 64)
    sr300.formats = {"Z16 ": {(64, 48): [60]}}
    sr300.play(Burst(frames_from_arrays(imgs[:5])), FakeFrame(imgs[5]))
    with V4L2DepthReader("/dev/video0", width=64, height=48, os_layer=fake, buffer_count=2) as r:
        frames = read_all(r, 3)
    assert [f.sequence for f in frames] == [0, 1, 5]
    assert np.array_equal(frames[2].depth, imgs[5])
    assert frames[2].dropped_before == 3 and r.stats.drops == 3
    assert sr300.frames_lost_no_buffer == 3


def test_error_flag_and_short_frame_are_corrupt(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 3)
    sr300.play(FakeFrame(imgs[0], error=True), FakeFrame(imgs[1], bytesused=1000), FakeFrame(imgs[2]))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        a, b, c = read_all(r, 3)
    assert a.flags & FrameFlags.CORRUPT and b.flags & FrameFlags.CORRUPT
    assert not c.flags & FrameFlags.CORRUPT
    assert b.metadata["bytesused"] == 1000
    assert r.stats.corrupt == 2 and r.stats.frames == 3  # flagged, delivered, not dropped


def test_eagain_and_stall(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 2)
    sr300.play(Spurious(), FakeFrame(imgs[0]), Stall(2_000_000_000), FakeFrame(imgs[1]))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        a = r.read(0.5)
        assert r.stats.eagain == 1
        assert r.read(0.5) is None  # the stall outlasts the timeout
        b = r.read(5.0)
    assert np.array_equal(a.depth, imgs[0]) and np.array_equal(b.depth, imgs[1])
    assert b.sequence == 1 and b.dropped_before == 0
    # no sequence gap shows it, so the time does: the frame that ends the stall is flagged, with the gap
    assert not a.flags & FrameFlags.STALLED_BEFORE
    assert b.flags & FrameFlags.STALLED_BEFORE and not b.flags & FrameFlags.DROPPED_BEFORE
    assert 2_000_000_000 <= b.metadata["stall_ns"] <= 2_600_000_000  # the stall, and the 0.5 s read that timed out
    assert r.stats.stalls == 1 and r.stats.drops == 0


def test_lost_frames_and_a_steady_stream_are_not_stalls(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 4, 48, 64)
    sr300.formats = {"Z16 ": {(64, 48): [60]}}
    # 30 frames lost in the kernel (their sequence numbers consumed, their time passed): a drop, not a stall
    period = 16_666_667
    ts = [3_000_000_000_000 + k * period for k in (0, 1, 32, 33)]
    sr300.play(*frames_from_arrays(imgs, ts, sequences=[0, 1, 32, 33]))
    with V4L2DepthReader("/dev/video0", width=64, height=48, os_layer=fake) as r:
        frames = read_all(r, 4)
    assert frames[2].flags & FrameFlags.DROPPED_BEFORE and frames[2].dropped_before == 30
    assert not any(f.flags & FrameFlags.STALLED_BEFORE for f in frames)
    assert r.stats.stalls == 0


def test_sequence_wraps_at_32_bits_without_drops(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 3, 48, 64)
    sr300.formats = {"Z16 ": {(64, 48): [60]}}
    sr300.play(*frames_from_arrays(imgs, sequences=[2**32 - 2, 2**32 - 1, 2**32]))
    with V4L2DepthReader("/dev/video0", width=64, height=48, os_layer=fake) as r:
        frames = read_all(r, 3)
    assert [f.metadata["driver_sequence"] for f in frames] == [2**32 - 2, 2**32 - 1, 0]
    assert r.stats.drops == 0


def test_sequence_tracker() -> None:
    t = SequenceTracker(8)
    assert [t.update(s) for s in (250, 251, 255, 0, 3)] == [0, 0, 3, 0, 2]
    assert t.update(1) == 0 and t.resets == 1  # backwards: reset, not 254 drops


def test_inzi_split_and_embedded_timestamp_pixels(fake, sr300, rng) -> None:
    ir = rng.integers(0, 1024, (480, 640), dtype=np.uint16)
    depth = rng.integers(0, 65535, (480, 640), dtype=np.uint16)
    sr300.play(FakeFrame(depth, ir=ir))
    with V4L2DepthReader("/dev/video0", pixel_format="INZI", os_layer=fake) as r:
        fr = r.read(0.5)
    assert fr.pixel_format == "INZI"
    assert np.array_equal(fr.ir, ir) and np.array_equal(fr.depth, depth)
    assert fr.untrusted_prefix_px == 2
    assert fr.metadata["embedded_u32"] == int(ir[0, 0]) | (int(ir[0, 1]) << 16)
    mask = fr.trusted_mask()
    assert not mask[0, 0] and not mask[0, 1] and mask[0, 2] and mask.sum() == 640 * 480 - 2


def test_padded_lines(fake, sr300, rng) -> None:
    sr300.bytes_per_line_pad = 64
    imgs = depth_images(rng, 1)
    sr300.play(FakeFrame(imgs[0]))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        fr = r.read(0.5)
    assert r.bytes_per_line == 640 * 2 + 64
    assert np.array_equal(fr.depth, imgs[0]) and fr.depth.flags["C_CONTIGUOUS"]


def test_depth_units_from_device_control_and_configuration(fake, sr300, rng) -> None:
    sr300.controls = {"Brightness": 0, "Depth Units": 125}
    sr300.card = "Some Depth Camera"
    sr300.play(FakeFrame(depth_images(rng, 1)[0]))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        fr = r.read(0.5)
    assert r.depth_scale_source == "device" and fr.depth_scale_m == pytest.approx(0.000125)
    assert fr.untrusted_prefix_px == 0  # not an SR300
    r2 = V4L2DepthReader("/dev/video0", os_layer=fake, depth_scale_m=0.001, untrusted_prefix_px=0)
    r2.open()
    assert r2.depth_scale_source == "configured" and r2.depth_scale_m == 0.001
    r2.close()
    sr300.controls = {}
    r3 = V4L2DepthReader("/dev/video0", os_layer=fake)
    r3.open()
    assert r3.depth_scale_source == "default" and r3.depth_scale_m == 0.001
    r3.close()


def test_uvc_metadata_node_and_hardware_clock(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 3)
    pts = [2**32 - 20_000, 2**32 - 3_333, 13_334]  # wraps between the 2nd and 3rd frame
    sr300.play(*(FakeFrame(im, pts=p, meta_host_ns=7_000 + i) for i, (im, p) in enumerate(zip(imgs, pts))))
    with V4L2DepthReader("/dev/video0", os_layer=fake, metadata_device="/dev/video1", device_clock_hz=1e6) as r:
        frames = read_all(r, 3)
    assert [f.metadata["uvc_pts"] for f in frames] == pts
    assert [f.metadata["uvc_host_ns"] for f in frames] == [7_000, 7_001, 7_002]
    assert all(f.domain is TimestampDomain.HARDWARE for f in frames)
    d = [f.device_time_ns for f in frames]
    assert d[1] - d[0] == 16_667_000 and d[2] - d[1] == 16_667_000  # unwrapped, us -> ns
    assert all("uvc_scr_stc" in f.metadata and f.metadata["uvc_meta_blocks"] == 2 for f in frames)


def test_missing_metadata_is_counted(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 2)
    sr300.play(FakeFrame(imgs[0], no_meta=True), FakeFrame(imgs[1]))
    with V4L2DepthReader("/dev/video0", os_layer=fake, metadata_device="/dev/video1") as r:
        a, b = read_all(r, 2)
    assert a.metadata.get("uvc_meta_missing") == 1 and "uvc_pts" in b.metadata
    assert a.domain is TimestampDomain.V4L2_MONOTONIC  # no clock rate configured
    assert r.stats.metadata_missing == 1


def test_parse_uvc_meta_truncated() -> None:
    block = struct.pack("<QHBB", 99, 7, 12, 0x0C) + struct.pack("<IIH", 1, 2, 0x0803)
    entries = parse_uvc_meta(block + block[:15])
    assert entries == [{"host_ns": 99, "host_sof": 7, "header_flags": 12, "pts": 1, "scr_stc": 2,
                        "scr_sof": 3, "truncated": 1}]
    assert parse_uvc_meta(b"") == []


def test_unplug_replug_reports_gap_and_keeps_sequence_monotonic(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 4)
    sr300.play(*frames_from_arrays(imgs[:2]), Unplug(absent_opens=2, denied_opens=1), *frames_from_arrays(imgs[2:]))
    with V4L2DepthReader("/dev/video0", os_layer=fake, reconnect_backoff_s=(0.1, 0.3)) as r:
        frames = read_all(r, 4, timeout_s=5.0)
    assert [np.array_equal(f.depth, im) for f, im in zip(frames, imgs)] == [True] * 4
    after = frames[2]
    assert after.flags & FrameFlags.AFTER_RECONNECT and after.flags & FrameFlags.DROPPED_BEFORE
    assert after.metadata["driver_sequence"] == 0  # the driver restarted its count
    gap = after.metadata["reconnect_gap_ns"]
    assert after.dropped_before == round(gap * 60 / 1e9) - 1 > 0
    seqs = [f.sequence for f in frames]
    assert seqs == sorted(seqs) and seqs[2] == seqs[1] + 1 + after.dropped_before and seqs[3] == seqs[2] + 1
    assert r.stats.unplugs == 1 and r.stats.reconnects == 1
    assert fake.sleeps == pytest.approx([0.1, 0.2, 0.3])  # exponential backoff, capped


def test_replug_under_another_node_found_by_serial(fake, sr300, rng, tmp_path: pathlib.Path) -> None:
    fake.write_sysfs(tmp_path)
    imgs = depth_images(rng, 2)
    sr300.play(FakeFrame(imgs[0]), Unplug(absent_opens=0, new_path="/dev/video4"), FakeFrame(imgs[1]))

    def rewrite_sysfs(_s: float) -> None:
        import shutil

        shutil.rmtree(tmp_path)
        fake.write_sysfs(tmp_path)

    with V4L2DepthReader(f"serial:{sr300.serial}", os_layer=fake, sysfs_root=str(tmp_path)) as r:
        assert r.path == "/dev/video0"
        a = r.read(0.5)
        fake.sleep = lambda s: (rewrite_sysfs(s), FakeV4L2.sleep(fake, s))  # sysfs changes while we back off
        b = r.read(5.0)
    assert r.path == "/dev/video4" and b.flags & FrameFlags.AFTER_RECONNECT
    assert np.array_equal(a.depth, imgs[0]) and np.array_equal(b.depth, imgs[1])


def test_unplug_without_reconnect_raises(fake, sr300, rng) -> None:
    sr300.play(FakeFrame(depth_images(rng, 1)[0]), Unplug(absent_opens=None))
    with V4L2DepthReader("/dev/video0", os_layer=fake, reconnect=False) as r:
        r.read(0.5)
        with pytest.raises(DeviceUnpluggedError, match="unplugged mid-stream after 1 frames"):
            r.read(0.5)
    assert r.stats.unplugs == 1


def test_no_such_device(fake, sr300, tmp_path) -> None:
    fake.write_sysfs(tmp_path)
    with pytest.raises(NoSuchDeviceError, match=r"no such V4L2 device '/dev/video9'.*/dev/video0"):
        V4L2DepthReader("/dev/video9", os_layer=fake, sysfs_root=str(tmp_path)).open()
    with pytest.raises(NoSuchDeviceError, match="no V4L2 node matches 'serial:nope'.*0123456789AB"):
        V4L2DepthReader("serial:nope", os_layer=fake, sysfs_root=str(tmp_path)).open()


def test_permission_denied_names_the_group(fake, sr300) -> None:
    sr300.permission_denied = True
    with pytest.raises(DevicePermissionError, match="permission denied opening /dev/video0.*group.*usermod -aG video"):
        V4L2DepthReader("/dev/video0", os_layer=fake).open()


def test_busy(fake, sr300) -> None:
    first = V4L2DepthReader("/dev/video0", os_layer=fake)
    first.start()
    try:
        with pytest.raises(DeviceBusyError, match="busy.*fuser -v /dev/video0"):
            V4L2DepthReader("/dev/video0", os_layer=fake).open()
    finally:
        first.close()
    V4L2DepthReader("/dev/video0", os_layer=fake).open()  # free again once the first closed


def test_unsupported_format_lists_what_the_device_offers(fake, sr300) -> None:
    sr300.formats = {"Z16 ": {(640, 480): [60, 30]}, "YUYV": {(640, 480): [30]}}
    with pytest.raises(UnsupportedFormatError, match=r"pixel format 'INZI' is not offered.*'Z16': 640x480@60/30"):
        V4L2DepthReader("/dev/video0", pixel_format="INZI", os_layer=fake).open()
    with pytest.raises(UnsupportedFormatError, match=r"size 1280x720"):
        V4L2DepthReader("/dev/video0", width=1280, height=720, os_layer=fake).open()
    with pytest.raises(UnsupportedFormatError, match=r"90 fps"):
        V4L2DepthReader("/dev/video0", fps=90, os_layer=fake).open()
    with pytest.raises(UnsupportedFormatError, match="not decoded"):
        V4L2DepthReader("/dev/video0", pixel_format="YUYV", os_layer=fake)
    with pytest.raises(UnsupportedFormatError, match="metadata node"):
        V4L2DepthReader("/dev/video1", os_layer=fake).open()
    assert not fake._fds  # every failed open closed its fd


def test_open_by_name_usb_and_auto_metadata(fake, sr300, tmp_path, rng) -> None:
    fake.write_sysfs(tmp_path)
    assert resolve_device("name:sr300", str(tmp_path))[0] == "/dev/video0"
    assert resolve_device("usb:2-1", str(tmp_path))[0] == "/dev/video0"
    sr300.play(FakeFrame(depth_images(rng, 1)[0]))
    with V4L2DepthReader("name:SR300", os_layer=fake, sysfs_root=str(tmp_path), metadata_device="auto") as r:
        fr = r.read(0.5)
    assert "uvc_pts" in fr.metadata


def test_read_before_start_and_iteration_stop(fake, sr300, rng) -> None:
    r = V4L2DepthReader("/dev/video0", os_layer=fake)
    with pytest.raises(ReaderStateError):
        r.read()
    sr300.play(*frames_from_arrays(depth_images(rng, 5)))
    got = []
    for fr in r:
        got.append(fr.sequence)
        if len(got) == 3:
            r.request_stop()
    r.close()
    assert got == [0, 1, 2]
    assert fake.calls["open"] == fake.calls["close"]


def test_fourcc() -> None:
    assert str_to_fourcc("Z16") == str_to_fourcc("Z16 ") == 0x2036315A


def test_queue_error_before_disconnect_is_an_unplug(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 2)
    sr300.play(FakeFrame(imgs[0]), Unplug(eio_first=True), FakeFrame(imgs[1]))
    with V4L2DepthReader("/dev/video0", os_layer=fake) as r:
        a, b = read_all(r, 2, timeout_s=5.0)
    assert b.flags & FrameFlags.AFTER_RECONNECT and np.array_equal(b.depth, imgs[1])
    assert r.stats.unplugs == 1 and r.stats.reconnects == 1


def test_sr300_embedded_timestamp_as_hardware_clock(fake, sr300, rng) -> None:
    ticks = [2**32 - 1_000 + i * 1_666_667 for i in range(3)]  # 60 fps in 10 ns ticks, wrapping after the 1st
    imgs = []
    for t in ticks:
        d = rng.integers(0, 65535, (480, 640), dtype=np.uint16)
        t &= 0xFFFFFFFF
        d[0, 0], d[0, 1] = t & 0xFFFF, t >> 16  # the firmware writes the 32-bit tick count there
        imgs.append(d)
    sr300.play(*frames_from_arrays(imgs))
    with V4L2DepthReader("/dev/video0", os_layer=fake, embedded_timestamp=True) as r:
        frames = read_all(r, 3)
    assert all(f.domain is TimestampDomain.HARDWARE and f.untrusted_prefix_px == 2 for f in frames)
    assert [f.metadata["embedded_u32"] for f in frames] == [t & 0xFFFFFFFF for t in ticks]
    d = [f.device_time_ns for f in frames]
    assert d[1] - d[0] == 16_666_670 and d[2] - d[1] == 16_666_670  # 10 ns ticks, unwrapped across 2**32
    assert all(f.metadata["buffer_ns"] > 0 for f in frames)  # the V4L2 time is still there
    with pytest.raises(ValueError, match="embedded_timestamp needs untrusted_prefix_px >= 2"):
        V4L2DepthReader("/dev/video0", os_layer=fake, embedded_timestamp=True, untrusted_prefix_px=0)


def test_real_os_layer_with_the_syscalls_patched(fake, sr300, rng, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default RealOs path, with fcntl.ioctl / os.open / mmap.mmap / select.select / time patched in the
    reader's module namespace (the way linuxpy's own tests patch its module globals)."""
    import os
    import types

    import drivers.depth.v4l2 as v4l2

    class OsProxy:
        def __getattr__(self, name: str) -> object:
            return getattr(os, name)

        open = staticmethod(fake.open)
        close = staticmethod(fake.close)

        @staticmethod
        def stat(path: str) -> os.stat_result:
            raise FileNotFoundError(path)

    monkeypatch.setattr(v4l2, "os", OsProxy())
    monkeypatch.setattr(v4l2, "fcntl", types.SimpleNamespace(
        ioctl=lambda fd, req, arg, mutate: fake.ioctl(fd, req, arg)))
    monkeypatch.setattr(v4l2, "mmap", types.SimpleNamespace(
        mmap=lambda fd, length, flags, prot, offset: fake.mmap(fd, length, offset),
        MAP_SHARED=1, PROT_READ=1, PROT_WRITE=2))
    monkeypatch.setattr(v4l2, "select", types.SimpleNamespace(select=lambda r, w, x, t: (fake.select(r, t), [], [])))
    monkeypatch.setattr(v4l2, "time", types.SimpleNamespace(monotonic_ns=fake.monotonic_ns, sleep=fake.sleep))
    imgs = depth_images(rng, 2)
    sr300.play(*frames_from_arrays(imgs), Unplug(absent_opens=1), FakeFrame(imgs[0]))
    with V4L2DepthReader("/dev/video0") as r:
        assert isinstance(r.os, v4l2.RealOs)
        frames = read_all(r, 3, timeout_s=5.0)
    assert np.array_equal(frames[1].depth, imgs[1]) and frames[2].flags & FrameFlags.AFTER_RECONNECT
    assert fake.calls["open"] == 3 and not fake._fds


def test_stop_start_continues_the_sequence(fake, sr300, rng) -> None:
    imgs = depth_images(rng, 4)
    sr300.play(*frames_from_arrays(imgs[:2]))
    r = V4L2DepthReader("/dev/video0", os_layer=fake)
    r.start()
    first = read_all(r, 2)
    r.stop()
    sr300.play(*frames_from_arrays(imgs[2:]))
    r.start()
    second = read_all(r, 2)
    r.close()
    assert [f.sequence for f in first + second] == [0, 1, 2, 3]
    assert [f.metadata["driver_sequence"] for f in second] == [0, 1]  # the driver restarted at STREAMON
    assert r.stats.drops == 0 and all(f.flags == FrameFlags.NONE for f in second)


def test_transient_os_error_while_reconnecting_is_retried(fake, sr300, rng) -> None:
    """open() failing with EIO during re-enumeration used to escape read() as a bare OSError."""
    import errno

    imgs = depth_images(rng, 2)
    sr300.play(FakeFrame(imgs[0]), Unplug(absent_opens=0), FakeFrame(imgs[1]))
    real_open = fake.open
    calls = {"n": 0}

    def flaky_open(path: str, flags: int) -> int:
        calls["n"] += 1
        if calls["n"] == 2:  # the first re-open after the unplug
            raise OSError(errno.EIO, "Input/output error", path)
        return real_open(path, flags)

    fake.open = flaky_open
    with V4L2DepthReader("/dev/video0", os_layer=fake, reconnect_backoff_s=(0.1, 0.2)) as r:
        a = r.read(0.5)
        b = r.read(5.0)
    assert np.array_equal(a.depth, imgs[0]) and np.array_equal(b.depth, imgs[1])
    assert b.flags & FrameFlags.AFTER_RECONNECT and r.stats.reconnects == 1 and calls["n"] >= 3
