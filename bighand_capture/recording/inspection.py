"""What `bighand-capture inspect` reports about recordings: counts, pairing, gaps, IK validity, integrity."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingReader
from drivers.depth.frame import FrameFlags

NO_GAP = np.iinfo(np.int64).min
"""``sensor_gap_ns`` placeholder of a sensor without a usable record (``bighand_capture.sync.synchroniser.NO_GAP``;
repeated here so that inspecting a file does not import the sync package). Never a gap: it is counted apart."""


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


def inspect_recording(paths: list[Path]) -> dict[str, Any]:
    """Summary of one file or a rotated set, as a JSON-ready dict."""
    reader = RecordingReader(paths, rotated=False)
    counts: Counter = Counter()
    first = last = None
    sync: Counter = Counter()
    reasons: Counter = Counter()
    joint_invalid: Counter = Counter()
    gaps: list[np.ndarray] = []
    frames_without_gap = 0  # annotations with at least one sensor's gap = NO_GAP (no usable record)
    sensor_gaps_missing = 0  # NO_GAP entries in all (one per sensor without a usable record)
    frames_ik_valid = 0
    frames_annotated = 0
    frames_timing_unlocked = 0  # annotations decided before every clock model had locked
    depth_seq: list[int] = []
    depth_first = depth_last = None  # capture times (log times) of the first and last depth frame, ns
    dropped_before = 0
    stalls = 0
    samples = 0
    codec = Counter()
    markers: list[dict[str, Any]] = []
    for topic, t, msg, _path in reader.iter_messages():
        counts[topic] += 1
        first = t if first is None else min(first, t)
        last = t if last is None else max(last, t)
        if topic == S.TOPIC_ANNOTATION:
            sync[msg.sync_class] += 1
            if msg.timing_unlocked:
                frames_timing_unlocked += 1
            if msg.sync_class == "rejected":
                reasons[msg.sync_reason or "unspecified"] += 1
            if len(msg.sensor_gap_ns):
                g_frame = np.asarray(msg.sensor_gap_ns, np.int64)
                missing = g_frame == NO_GAP
                n_missing = int(missing.sum())
                if n_missing:
                    frames_without_gap += 1
                    sensor_gaps_missing += n_missing
                    g_frame = g_frame[~missing]
                gaps.append(g_frame)
            if msg.annotated:
                frames_annotated += 1
                valid = list(msg.joint_valid)
                if all(valid):
                    frames_ik_valid += 1
                for reason, ok in zip(msg.joint_reason, valid):
                    if not ok:
                        joint_invalid[reason or "unspecified"] += 1
        elif topic == S.TOPIC_DEPTH_META:
            depth_seq.append(msg.sequence)
            depth_first = t if depth_first is None else min(depth_first, t)
            depth_last = t if depth_last is None else max(depth_last, t)
            dropped_before += msg.dropped_before
            if msg.flags & FrameFlags.STALLED_BEFORE:
                stalls += 1
            codec[msg.codec] += 1
        elif topic == S.TOPIC_TRACKER_SAMPLES:
            samples += len(msg.unit)
        elif topic == S.TOPIC_MARKERS:
            markers.append({"log_time_ns": int(t), "capture_ns": int(msg.capture_ns), "kind": msg.kind,
                            "text": msg.text})
    g = np.abs(np.concatenate(gaps)) if gaps else np.zeros(0, np.int64)
    seq = np.asarray(sorted(depth_seq), np.int64)
    seq_missing = int((np.diff(seq) - 1).clip(0).sum()) if seq.size > 1 else 0
    duration = (last - first) / 1e9 if first is not None else 0.0
    return {
        "files": [str(p) for p in reader.paths],
        "metadata": reader.metadata.get("session", {}),
        "attachments": sorted(reader.attachments),
        "duration_s": duration,
        "start_time_ns": first,
        "end_time_ns": last,
        "channels": dict(sorted(counts.items())),
        "depth": {
            "frames": len(depth_seq),
            "codec": dict(codec),
            # over the frames' own span: the file's (first to last message of any channel) is longer
            "fps": (len(depth_seq) - 1) / ((depth_last - depth_first) / 1e9)
            if depth_first is not None and depth_last > depth_first
            else None,
            "sequence_gaps_frames": seq_missing,
            "dropped_before_reported": dropped_before,
            "stalls": stalls,  # frames flagged STALLED_BEFORE: the camera sent nothing for a while
        },
        "tracker_samples": samples,
        "markers": sorted(markers, key=lambda m: m["log_time_ns"]),
        "frames": {
            "annotations": sum(sync.values()),
            "by_sync_class": dict(sync),
            "rejected_by_reason": dict(reasons),
            "without_annotation": max(len(depth_seq) - sum(sync.values()), 0),
            "timing_unlocked": frames_timing_unlocked,
        },
        "gap_ns": {
            "count": int(g.size),
            "median_abs": _pct(g, 50),
            "p99_abs": _pct(g, 99),
            "max_abs": float(g.max()) if g.size else None,
            "over_0_7_ms": int((g > 700_000).sum()),
            # the NO_GAP placeholder is not a gap: such sensors are counted here, not in the statistics
            "frames_without_gap": frames_without_gap,
            "sensor_gaps_missing": sensor_gaps_missing,
        },
        "ik": {
            "frames_annotated": frames_annotated,
            "frames_all_joints_valid": frames_ik_valid,
            "invalid_joints_by_reason": dict(joint_invalid),
        },
        "integrity": [i.to_dict() for i in reader.integrity],
        "ok": all(i.ok for i in reader.integrity),
    }


def _counts(counts: dict[str, int], empty: str = "none") -> str:
    """{"paired": 8, "rejected": 2} -> "paired 8, rejected 2" (what a reader reads, not a Python repr)."""
    return ", ".join(f"{k} {v}" for k, v in counts.items()) or empty


def recording_sets(paths: list[Path]) -> list[list[Path]]:
    """Group files into recordings: the files of one rotated set together (in file order), every other
    file on its own, so that unrelated sessions given together are never merged into one report.

    A directory stands for every ``*.mcap`` in it (a session directory holds one set). Files of a set
    share their session metadata (subject, session, ``realtime_offset_ns``, ``first_file``); a file
    without it is a set of its own.
    """
    files: list[Path] = []
    for p in paths:
        files.extend(sorted(p.glob("*.mcap")) if p.is_dir() else [p])
    sets: dict[tuple, list[tuple[int, Path]]] = {}
    for f in dict.fromkeys(files):  # the same file named twice is read once
        reader = RecordingReader([f], rotated=False)
        try:
            reader.load_head()
        except Exception:  # noqa: BLE001 - not MCAP, unreadable: inspect_recording says what is wrong
            reader.metadata = {}
        md = reader.metadata.get("session")
        if not md or "first_file" not in md:
            sets[("file", str(f))] = [(0, f)]
            continue
        key = (str(f.parent.resolve()), md.get("first_file"), md.get("subject"), md.get("session"),
               md.get("realtime_offset_ns"))
        sets.setdefault(key, []).append((int(md.get("file_index", "0") or 0), f))
    return [[f for _, f in sorted(members)] for members in sets.values()]


def format_report(r: dict[str, Any]) -> str:
    """The human form of ``inspect_recording``'s dict."""
    lines = [f"files: {', '.join(r['files'])}"]
    md = r["metadata"]
    if md:
        lines.append(
            f"session: subject={md.get('subject', '')} session={md.get('session', '')} mode={md.get('mode', '')}"
        )
    lines.append(f"duration: {r['duration_s']:.3f} s")
    lines.append("channels:")
    width = max((len(t) for t in r["channels"]), default=0)
    for topic, n in r["channels"].items():
        lines.append(f"  {topic:<{width}} {n:>9}")
    d = r["depth"]
    fps = f"{d['fps']:.2f}" if d["fps"] else "-"
    lines.append(
        f"depth: {d['frames']} frames ({fps} fps), codec {_counts(d['codec'])}, "
        f"sequence gaps {d['sequence_gaps_frames']}, stalls {d['stalls']}"
    )
    f = r["frames"]
    lines.append(
        f"frames: {_counts(f['by_sync_class'])}; rejected by reason: {_counts(f['rejected_by_reason'])}; "
        f"{f['without_annotation']} without annotation"
    )
    if f.get("timing_unlocked"):
        lines.append(f"timing: {f['timing_unlocked']} annotations decided before every clock model had locked "
                     "(timing_unlocked: clocks warming up)")
    g = r["gap_ns"]
    if g["count"]:
        lines.append(
            f"gaps: median |gap| {g['median_abs'] / 1e3:.1f} us, p99 {g['p99_abs'] / 1e3:.1f} us, "
            f"max {g['max_abs'] / 1e3:.1f} us, {g['over_0_7_ms']} over 0.7 ms"
        )
    if g.get("frames_without_gap"):
        lines.append(
            f"gaps: {g['frames_without_gap']} frames with a sensor without a usable record "
            f"({g['sensor_gaps_missing']} sensor entries, not in the gap statistics)"
        )
    ik = r["ik"]
    lines.append(
        f"IK: {ik['frames_all_joints_valid']}/{ik['frames_annotated']} frames with all joints valid; "
        f"invalid joints by reason: {_counts(ik['invalid_joints_by_reason'])}"
    )
    start = r.get("start_time_ns") or 0
    markers = r.get("markers", [])
    lines.append(f"markers: {len(markers)}" + (" (time from the file's start)" if markers else ""))
    for m in markers:
        text = f"  {m['text']}" if m["text"] else ""
        lines.append(f"  {(m['log_time_ns'] - start) / 1e9:9.3f} s  {m['kind']}{text}")
    for i in r["integrity"]:
        state = "ok" if i["ok"] else ("INCOMPLETE" if not i["complete"] else "DAMAGED")
        extra = (
            ""
            if i["ok"]
            else " ("
            + "; ".join(
                [f"{i['size_bytes'] - i['valid_bytes']} bytes unreadable"]
                + (
                    [f"{i['salvaged_messages']} messages salvaged from the cut chunk"]
                    if i["salvaged_messages"]
                    else []
                )
                + list(i["errors"])
            )
            + ")"
        )
        lines.append(f"integrity: {i['path']}: {state}{extra}")
    return "\n".join(lines)
