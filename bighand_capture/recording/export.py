"""Export recordings to the BigHand2.2M layout (what `bighand-capture export` writes).

Per input file, a folder ``DIR/<subject>/<session>/<file stem>/`` (subject and session from the file's
session metadata, so sessions of the same name from different subjects never meet) with
  - ``image_D%08d.png``: depth as 16-bit PNG in millimetres (numbered from 1 in file order),
  - ``annotation.txt``: one line per image: the image name then 63 floats, the 21 joints' x y z in
    camera coordinates, mm, in the BigHand2.2M joint order,
  - ``intrinsics.txt``: ``fx fy cx cy width height`` (pixels) from /camera/calibration,
  - ``frames.tsv``: which recorded frame each image is: image name, depth sequence, capture time
    (CLOCK_MONOTONIC ns, as in the recording) and the same as UTC,
  - ``.complete``: written last, JSON: the source file(s) with their SHA-256 and the counts. A folder
    with it is skipped on a re-run when its source has the same content (resumable), and refused when
    it was completed from a different file (never silently taken for this one's export).
Images are written to a temporary name and renamed, so an interrupted export never leaves a torn PNG.
The folder is made once the file has been read (at its first image, or before its text files): a
file that cannot be read leaves no folder behind; one with nothing to export gets a folder whose
``.complete`` says why.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingError, RecordingReader
from bighand_capture.recording.writer import rotated_path
from bighand_capture.service.sessions import SessionError, validate_name

COMPLETE_MARKER = ".complete"
ANNOTATION_FILE = "annotation.txt"
INTRINSICS_FILE = "intrinsics.txt"
FRAMES_FILE = "frames.tsv"
FRAMES_HEADER = "image\tdepth_sequence\tcapture_ns\tcapture_utc\n"
COMPLETE_FORMAT = 1  # version of the .complete JSON (docs/FORMAT.md, export layout)
_JOINT_FORMAT = "{:.4f}".format  # one joint coordinate in annotation.txt (mm, 4 decimals)


class ExportError(Exception):
    """A file cannot be exported where asked: the message names the file(s) and the folder."""


@dataclass(slots=True)
class ExportResult:
    """What was exported from one file, and what was left out (and why): nothing silently."""

    source: Path
    folder: Path
    frames: int
    skipped_invalid: (
        int  # annotated, but not every joint valid (exported with include_invalid)
    )
    skipped_existing: bool
    problems: list[str]
    rejected: int = 0  # sync rejected the frame (no joints)
    without_joints: int = 0  # accepted by sync but no joints (IK did not run)
    without_annotation: int = 0  # depth frames in the file with no annotation at all
    timing_unlocked: int = 0  # exported, but annotated while a clock model was not yet locked
    # staged exports: each image's SHA-256 (hex) and size in bytes, taken from the bytes as written
    image_hashes: dict[str, tuple[str, int]] = field(default_factory=dict)


def _next_in_set(src: Path) -> Path:
    """The file after ``src`` in its rotated set (``x.mcap`` -> ``x.0001.mcap`` -> ``x.0002.mcap``)."""
    stem, dot, index = src.stem.rpartition(".")
    if dot and len(index) == 4 and index.isdigit():
        return rotated_path(src.with_name(f"{stem}.mcap"), int(index) + 1)
    return rotated_path(src, 1)


def export_folder(src: Path, out_dir: Path) -> Path:
    """Where ``src`` is exported: ``out_dir/<subject>/<session>/<file stem>``, from its session metadata.

    Raises ExportError when the file has no session metadata or its names are not safe path parts
    (the service only records names that are).
    """
    try:
        info = RecordingReader([src], rotated=False).read_session()
    except (RecordingError, OSError) as exc:
        raise ExportError(f"{src}: {exc}") from None
    try:
        subject = validate_name("subject", info.subject)
        session = validate_name("session", info.session)
    except SessionError as exc:
        raise ExportError(
            f"{src}: its session metadata cannot name an export folder ({exc})"
        ) from None
    return out_dir / subject / session / src.stem


def _identity(path: Path, digest: str) -> dict[str, object]:
    """How ``.complete`` names a source file: path, content hash, and size/mtime for the fast re-run check."""
    st = path.stat()
    return {"path": str(path.resolve()), "sha256": digest, "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def _unchanged(recorded: dict, path: Path) -> bool:
    """The same file, untouched since it was exported (same path, size and mtime): no need to hash it again.

    Why: a re-run over a dataset would otherwise read every finished file once more just to skip it.
    Anything else (moved, copied, touched, or another file) is decided by the SHA-256.
    """
    st = path.stat()
    return (recorded.get("path") == str(path.resolve()) and recorded.get("size_bytes") == st.st_size
            and recorded.get("mtime_ns") == st.st_mtime_ns)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's content (what ``.complete`` records to recognise its source)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def read_complete(folder: Path) -> dict | None:
    """The ``.complete`` record of an export folder, or None when the folder is not finished.

    Raises ExportError when the marker exists but is not this format's JSON (e.g. written by an
    older version that did not record its source): such a folder cannot be matched to a file.
    """
    path = folder / COMPLETE_MARKER
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        rec = json.loads(text)
        rec["source"]["sha256"]
    except (ValueError, KeyError, TypeError):
        raise ExportError(
            f"{path} does not record which file it was exported from; move the folder away or "
            f"delete it to export again"
        ) from None
    return rec


def export_file(
    src: Path,
    out_dir: Path,
    include_invalid: bool = False,
    folder: Path | None = None,
    staged: bool = False,
) -> ExportResult:
    """Export one recording file; frames whose joints are not all valid are skipped unless asked.

    ``folder`` defaults to ``export_folder(src, out_dir)``. A folder already completed from a file
    with the same content is skipped; one completed from another file raises ExportError naming
    both (two subjects' sessions of the same name must never be taken for each other).
    The annotations of a file's last frames are in the next file of its rotated set when the writer
    rotated between a frame and its annotation; that file, if present, is read up to them. Every
    depth frame not exported is counted by reason in the result (and the ``.complete`` marker).
    ``staged``: ``folder`` is a new private folder published whole by one rename afterwards (the
    dataset build), so each image is written in place: no per-image temporary file and rename, and no
    image of an earlier, interrupted export to keep.
    """
    if folder is None:
        folder = export_folder(src, out_dir)
    done = read_complete(folder)
    if done is not None and _unchanged(done["source"], src):
        return ExportResult(src, folder, 0, 0, True, [])
    digest = file_sha256(src)
    if done is not None:
        if done["source"]["sha256"] == digest:
            return ExportResult(src, folder, 0, 0, True, [])
        raise ExportError(
            f"{folder} was completed from {done['source'].get('path')!s} (sha256 "
            f"{done['source']['sha256'][:12]}...), not from {src} (sha256 {digest[:12]}...): a "
            f"different recording of the same subject and session; export it to another directory"
        )
    offset_ns = RecordingReader([src], rotated=False).read_session().realtime_offset_ns
    nxt = _next_in_set(src)
    reader = RecordingReader([src, nxt] if nxt.is_file() else [src], rotated=False)
    lines: list[str] = []
    frame_lines: list[str] = []
    skipped = rejected = without_joints = yielded = timing_unlocked = 0
    folder_prefix = os.path.join(str(folder), "")
    image_hashes: dict[str, tuple[str, int]] = {}
    n = 0
    for fr in reader.iter_annotated_frames(include_rejected=True, first_of=(S.TOPIC_CALIBRATION,), in_mm=True):
        if fr.source != src:
            break  # annotations come in frame order: the rest belongs to the next file
        yielded += 1
        ann = fr.annotation
        if ann.sync_class == "rejected":
            rejected += 1
            continue
        if ann.joints_camera_mm is None:
            without_joints += 1
            continue
        if (
            not include_invalid
            and ann.joint_valid is not None
            and not bool(np.all(ann.joint_valid))
        ):
            skipped += 1
            continue
        n += 1
        if not ann.timing_locked:
            timing_unlocked += 1
        name = f"image_D{n:08d}.png"
        target = folder_prefix + name  # str, not Path: path objects cost more per frame than the rest
        if n == 1:  # made with the first image: a file that fails to read leaves no empty folder behind
            folder.mkdir(parents=True, exist_ok=True)
        if staged or not os.path.exists(target):
            ok, png = cv2.imencode(".png", fr.depth_mm)
            if not ok:
                raise OSError(f"could not encode {target}")
            # in a staged folder in place; else through a temporary name, so a killed export leaves no
            # half-written image under a final name
            written = target if staged else f"{folder_prefix}.{name}.tmp.png"
            with open(written, "wb") as f:
                f.write(png)
            if staged:  # the marker's hash, from the bytes written, not read back from the disk
                image_hashes[name] = (hashlib.sha256(png).hexdigest(), len(png))
            else:
                os.replace(written, target)
        joints = np.asarray(ann.joints_camera_mm, np.float64).reshape(-1).tolist()
        lines.append(name + "\t" + "\t".join(map(_JOINT_FORMAT, joints)))
        capture_ns = int(fr.meta.capture_ns)
        frame_lines.append(f"{name}\t{fr.meta.sequence}\t{capture_ns}\t{_utc(capture_ns + offset_ns)}\n")
    without_annotation = max(reader.depth_frames_per_file[src] - yielded, 0)
    # src was read to its end: a frame of the next file came, or the iteration ended
    intr = reader.first_messages.get((src, S.TOPIC_CALIBRATION))
    problems = [i.describe() for i in reader.integrity if i.path == src and not i.ok]
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_write(folder / ANNOTATION_FILE, "".join(line + "\n" for line in lines))
    _atomic_write(folder / FRAMES_FILE, FRAMES_HEADER + "".join(frame_lines))
    if intr is not None:
        k = list(intr.K)
        _atomic_write(
            folder / INTRINSICS_FILE,
            f"{k[0]} {k[4]} {k[2]} {k[5]} {intr.width} {intr.height}\n",
        )
    if intr is None:
        problems.append(
            f"{src} has no /camera/calibration message: {INTRINSICS_FILE} not written"
        )
    if without_annotation:
        problems.append(
            f"{src}: {without_annotation} depth frames have no annotation (not exported)"
        )
    record = {
        "format": COMPLETE_FORMAT,
        "source": _identity(src, digest),
        # the next file of the set, read only for the annotations of this file's last frames
        "next_file": (
            _identity(nxt, file_sha256(nxt)) if nxt.is_file() else None
        ),
        "frames": n,
        "left_out": {
            "invalid_joints": skipped,
            "rejected_by_sync": rejected,
            "without_joints": without_joints,
            "without_annotation": without_annotation,
        },
        "timing_unlocked": timing_unlocked,
    }
    _atomic_write(folder / COMPLETE_MARKER, json.dumps(record, indent=2) + "\n")
    return ExportResult(
        src,
        folder,
        n,
        skipped,
        False,
        problems,
        rejected,
        without_joints,
        without_annotation,
        timing_unlocked,
        image_hashes,
    )


@functools.lru_cache(maxsize=4)
def _utc_second(sec: int) -> str:
    return datetime.datetime.fromtimestamp(sec, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")


def _utc(realtime_ns: int) -> str:
    """CLOCK_REALTIME ns as ISO 8601 UTC with microseconds (e.g. 2026-12-18T17:33:13.123456Z); the
    second's text is formatted once for its 60 frames."""
    sec, ns = divmod(realtime_ns, 1_000_000_000)  # whole seconds: no float rounding of the microseconds
    return f"{_utc_second(sec)}.{ns // 1000:06d}Z"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def read_annotation_file(path: Path) -> dict[str, np.ndarray]:
    """Parse an annotation.txt back: image name -> (21, 3) joints mm (used by tests and checks)."""
    out: dict[str, np.ndarray] = {}
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) != 64:
            raise ValueError(
                f"{path}: line for {parts[:1]} has {len(parts) - 1} values, expected 63"
            )
        out[parts[0]] = np.asarray(parts[1:], np.float64).reshape(21, 3)
    return out
