"""Export recordings to the BigHand2.2M layout (what `bighand-capture export` writes).

Per input file, a folder ``DIR/<file stem>/`` with
  - ``image_D%08d.png``: depth as 16-bit PNG in millimetres (numbered from 1 in file order),
  - ``annotation.txt``: one line per image: the image name then 63 floats, the 21 joints' x y z in
    camera coordinates, mm, in the BigHand2.2M joint order,
  - ``intrinsics.txt``: ``fx fy cx cy width height`` (pixels) from /camera/calibration,
  - ``.complete``: written last; a folder with it is skipped on a re-run (resumable).
Images are written to a temporary name and renamed, so an interrupted export never leaves a torn PNG.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.recording.writer import rotated_path

COMPLETE_MARKER = ".complete"
ANNOTATION_FILE = "annotation.txt"
INTRINSICS_FILE = "intrinsics.txt"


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


def _next_in_set(src: Path) -> Path:
    """The file after ``src`` in its rotated set (``x.mcap`` -> ``x.0001.mcap`` -> ``x.0002.mcap``)."""
    stem, dot, index = src.stem.rpartition(".")
    if dot and len(index) == 4 and index.isdigit():
        return rotated_path(src.with_name(f"{stem}.mcap"), int(index) + 1)
    return rotated_path(src, 1)


def export_file(
    src: Path, out_dir: Path, include_invalid: bool = False
) -> ExportResult:
    """Export one recording file; frames whose joints are not all valid are skipped unless asked.

    The annotations of a file's last frames are in the next file of its rotated set when the writer
    rotated between a frame and its annotation; that file, if present, is read up to them. Every
    depth frame not exported is counted by reason in the result (and the ``.complete`` marker).
    """
    folder = out_dir / src.stem
    if (folder / COMPLETE_MARKER).exists():
        return ExportResult(src, folder, 0, 0, True, [])
    folder.mkdir(parents=True, exist_ok=True)
    nxt = _next_in_set(src)
    reader = RecordingReader([src, nxt] if nxt.is_file() else [src], rotated=False)
    lines: list[str] = []
    skipped = rejected = without_joints = yielded = timing_unlocked = 0
    n = 0
    for fr in reader.iter_annotated_frames(include_rejected=True):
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
        target = folder / name
        if not target.exists():
            tmp = folder / f".{name}.tmp.png"
            if not cv2.imwrite(str(tmp), fr.depth_mm):
                raise OSError(f"could not write {tmp}")
            os.replace(tmp, target)
        joints = np.asarray(ann.joints_camera_mm, np.float64).reshape(-1)
        lines.append(name + "\t" + "\t".join(f"{v:.4f}" for v in joints))
    without_annotation = max(reader.depth_frames_per_file[src] - yielded, 0)
    intr = None
    for _topic, _t, msg, _p in RecordingReader([src], rotated=False).iter_messages(
        [S.TOPIC_CALIBRATION]
    ):
        intr = msg
        break
    _atomic_write(folder / ANNOTATION_FILE, "".join(line + "\n" for line in lines))
    if intr is not None:
        k = list(intr.K)
        _atomic_write(
            folder / INTRINSICS_FILE,
            f"{k[0]} {k[4]} {k[2]} {k[5]} {intr.width} {intr.height}\n",
        )
    problems = [i.describe() for i in reader.integrity if i.path == src and not i.ok]
    if intr is None:
        problems.append(
            f"{src} has no /camera/calibration message: {INTRINSICS_FILE} not written"
        )
    if without_annotation:
        problems.append(
            f"{src}: {without_annotation} depth frames have no annotation (not exported)"
        )
    (folder / COMPLETE_MARKER).write_text(
        f"{n} frames\n{skipped} with invalid joints left out\n{rejected} rejected by sync\n"
        f"{without_joints} without joints\n{without_annotation} without annotation\n"
        f"{timing_unlocked} exported while a clock model was not yet locked\n"
    )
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
    )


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
