"""One unit of a dataset build: (recording or rotated set, hand model, calibration, options) -> one folder.

``run_unit(unit)`` is pure in what it makes: its folder's bytes depend only on the unit (the input
files' content and names, the options), never on which worker ran it, when, or what ran beside it, so
a build over any number of workers, in any order, locally or on Ray, gives the same bytes. Two kinds:

- ``export``: the BigHand2.2M folder of one recording file (recording/export.py), re-annotated first
  (its rotated set replayed with another hand model, calibration, config or sync mode) when asked;
- ``replay``: a rotated set re-annotated into one MCAP file, ``<folder>/<stem>.mcap``.

The folder is built in a private staging folder beside it (``.<name>.partial-<pid>-<hex>``), its
``.complete`` marker (docs/FORMAT.md) gets the content hash and size of every file, and only then the
folder is renamed into place (uploaded, marker last, for an object-storage URL). A killed build leaves
staging folders, never a folder without its marker; a re-run redoes exactly the units without one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bighand_capture.dataset import storage
from bighand_capture.recording.export import (
    COMPLETE_FORMAT,
    COMPLETE_MARKER,
    ExportError,
    _unchanged,
    export_file,
    file_sha256,
)

KINDS = ("export", "replay")


@dataclass(frozen=True, slots=True)
class Reannotation:
    """What a re-annotation runs with instead of the recording's own attachments (None: the recording's).

    Files are locations (paths or URLs) every worker can read; they are recorded by name and SHA-256.
    """

    hand: str | None = None
    calibration: str | None = None
    config: str | None = None
    sync_mode: str | None = None

    def asked(self) -> bool:
        """True when anything differs from a plain export of the recorded annotations."""
        return any(v is not None for v in (self.hand, self.calibration, self.config, self.sync_mode))


@dataclass(frozen=True, slots=True)
class WorkUnit:
    """One folder to build: what from, with what, and where (``output``: the folder's final location)."""

    kind: str
    source: str  # the recording file (export) or the first file of the rotated set
    output: str
    set_files: tuple[str, ...] = ()  # the rotated set, when it is read whole (replay, re-annotated export)
    next_file: str | None = None  # export: the next file of the set (its first annotations may be ours)
    include_invalid: bool = False
    reannotation: Reannotation = field(default_factory=Reannotation)
    depth_frames: int | None = None  # from the file's summary, for the progress bar

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unit kind {self.kind!r}: choose one of {', '.join(KINDS)}")


@dataclass(slots=True)
class UnitResult:
    """How a unit ended: ``done`` (built now), ``skipped`` (already complete from the same input) or
    ``failed`` (``error`` says why; nothing was published). ``record`` is the folder's marker."""

    unit: WorkUnit
    status: str
    record: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)
    error: str | None = None


def run_unit(unit: WorkUnit) -> UnitResult:
    """Build one unit's folder (see the module doc); any error is returned as a failed result, not raised.

    Why not raised: a pool or a Ray cluster then reports every file the same way, and the others go on.
    """
    try:
        done = _completed(unit)
        if done is not None:
            return UnitResult(unit, "skipped", done)
        with tempfile.TemporaryDirectory(prefix="bighand-unit-") as tmp:
            return _build(unit, Path(tmp))
    except Exception as exc:  # noqa: BLE001 - reported per file by the caller
        return UnitResult(unit, "failed", error=f"{type(exc).__name__}: {exc}" if not isinstance(
            exc, (ExportError, OSError, ValueError)) else str(exc))


def staging_prefix(output: str) -> str:
    """The name every staging folder of ``output`` starts with (beside it, hidden)."""
    name = output.rstrip("/").replace("\\", "/").rsplit("/", 1)[-1]
    return f".{name}.partial-"


def _completed(unit: WorkUnit) -> dict[str, Any] | None:
    """The folder's marker when it is complete from this unit's input; None when it is to be built.

    Raises ExportError when it was completed from other content or with other options: a folder is never
    silently taken for another file's (two subjects' sessions of one name) nor overwritten.
    """
    text = storage.read_text(storage.join(unit.output, COMPLETE_MARKER))
    if text is None:
        return None
    try:
        rec = json.loads(text)
        recorded = rec["source"]
        recorded["sha256"]
    except (ValueError, KeyError, TypeError):
        raise ExportError(f"{unit.output}/{COMPLETE_MARKER} does not record which file it was made from; "
                          "move the folder away or delete it to build it again") from None
    path = storage.local_path(unit.source)
    same = path is not None and _unchanged(recorded, path)
    if not same:
        digest = _sha256(unit.source)
        if recorded["sha256"] != digest:
            raise ExportError(f"{unit.output} was completed from {recorded.get('path')!s} (sha256 "
                              f"{recorded['sha256'][:12]}...), not from {unit.source} (sha256 {digest[:12]}...): "
                              "another recording of the same subject and session; build it into another directory")
    wanted = _reannotation_record(unit.reannotation) if unit.reannotation.asked() else None
    if rec.get("reannotated") != wanted:
        raise ExportError(f"{unit.output} was made with other re-annotation settings "
                          f"({rec.get('reannotated')} instead of {wanted}): build into another directory")
    return rec


def _sha256(location: str) -> str:
    path = storage.local_path(location)
    if path is not None:
        return file_sha256(path)
    h = hashlib.sha256()
    with storage.open_source(location) as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _identity(location: str, local: Path) -> dict[str, Any]:
    """How a marker names an input: as ``export`` does for a local file; a URL by itself, hash and size."""
    if storage.local_path(location) is not None:
        st = local.stat()
        return {"path": str(local.resolve()), "sha256": file_sha256(local), "size_bytes": st.st_size,
                "mtime_ns": st.st_mtime_ns}
    return {"path": location, "sha256": file_sha256(local), "size_bytes": local.stat().st_size,
            "mtime_ns": storage.mtime_ns(location)}


def _set_identities(unit: WorkUnit, inputs: Path) -> list[dict[str, Any]]:
    """The files of the unit's rotated set after its first, as the marker names them."""
    return [_identity(f, storage.local_path(f) or inputs / Path(f).name) for f in unit.set_files[1:]]


def _reannotation_record(r: Reannotation) -> dict[str, Any]:
    """The re-annotation settings as the marker records them: each file by name and SHA-256."""
    def named(location: str | None) -> dict[str, str] | None:
        return None if location is None else {"path": location, "sha256": _sha256(location)}

    return {"hand": named(r.hand), "calibration": named(r.calibration), "config": named(r.config),
            "sync_mode": r.sync_mode}


def _files_record(folder: Path, known: dict[str, tuple[str, int]] | None = None) -> dict[str, dict[str, Any]]:
    """Every file of a built folder but its marker, by name: SHA-256 and size in bytes (``known``: the
    hashes of files taken from their bytes as they were written, not read back)."""
    known = known or {}
    out = {}
    for name in sorted(e.name for e in os.scandir(folder) if e.is_file() and e.name != COMPLETE_MARKER):
        if name in known:
            digest, size = known[name]
        else:
            p = folder / name
            digest, size = file_sha256(p), p.stat().st_size
        out[name] = {"sha256": digest, "bytes": size}
    return out


def _staging(unit: WorkUnit, tmp: Path) -> Path:
    """A private folder to build in: beside the final one when local (one rename publishes it)."""
    final = storage.local_path(unit.output)
    if final is None:
        return tmp / "out"
    return final.parent / f"{staging_prefix(unit.output)}{os.getpid()}-{os.urandom(4).hex()}"


def _replay(unit: WorkUnit, first: Path, out: Path, scratch: Path) -> Any:
    """Re-annotate the unit's rotated set (fetched beside ``first``) into ``out``; option files fetched
    into ``scratch`` when remote (and recorded by the names the caller gave)."""
    from bighand_capture.service.replay import replay_recording

    r = unit.reannotation
    names = {"source": unit.source}
    files: dict[str, Path | None] = {}
    for key, location in (("hand", r.hand), ("calibration", r.calibration), ("config", r.config)):
        files[key] = None if location is None else storage.fetch(location, scratch / key)
        if location is not None and key != "config":
            names[key] = location
    return replay_recording(first, out, hand=files["hand"], calibration=files["calibration"],
                            config=files["config"], sync_mode=r.sync_mode, recorded_names=names)


def _build(unit: WorkUnit, tmp: Path) -> UnitResult:
    inputs = tmp / "in"
    first = storage.fetch(unit.source, inputs)
    for location in unit.set_files[1:]:
        storage.fetch(location, inputs)
    staged = _staging(unit, tmp)
    staged.mkdir(parents=True)
    try:
        problems: list[str] = []
        image_hashes: dict[str, tuple[str, int]] = {}
        if unit.kind == "replay":
            res = _replay(unit, first, staged / f"{first.stem}.mcap", tmp / "options")
            rec: dict[str, Any] = {"format": COMPLETE_FORMAT, "kind": "replay",
                                   "source": _identity(unit.source, first),
                                   "set": _set_identities(unit, inputs),
                                   "frames": res.frames, "annotated": res.annotated,
                                   "rejected": dict(sorted(res.rejected.items())), "tracker_reads": res.reads}
            if res.frames == 0 and res.reads == 0:
                raise ExportError(f"nothing to replay: {unit.source} has no readable depth frame or tracker read")
        else:
            src = first
            if unit.next_file is not None:
                storage.fetch(unit.next_file, inputs)
            if unit.reannotation.asked():
                src = tmp / "re" / f"{first.stem}.mcap"
                src.parent.mkdir()
                _replay(unit, first, src, tmp / "options")
            res = export_file(src, staged.parent, unit.include_invalid, folder=staged, staged=True)
            image_hashes = res.image_hashes
            problems = [p.replace(str(src), unit.source) for p in res.problems]
            rec = json.loads((staged / COMPLETE_MARKER).read_text())
            if storage.local_path(unit.source) is None or unit.reannotation.asked():
                rec["source"] = _identity(unit.source, first)  # not the scratch copy export_file read
            if unit.reannotation.asked():
                rec["next_file"] = None
                rec["set"] = _set_identities(unit, inputs)
            elif rec.get("next_file") is not None and unit.next_file is not None:
                nxt = storage.local_path(unit.next_file) or inputs / Path(unit.next_file).name
                rec["next_file"] = _identity(unit.next_file, nxt)
        if unit.reannotation.asked():
            rec["reannotated"] = _reannotation_record(unit.reannotation)
        rec["files"] = _files_record(staged, image_hashes)
        marker = staged / COMPLETE_MARKER
        marker.write_text(json.dumps(rec, indent=2) + "\n")
        if storage.read_text(storage.join(unit.output, COMPLETE_MARKER)) is not None:
            return UnitResult(unit, "skipped", rec, problems)  # another attempt finished it (same bytes)
        try:
            storage.publish(staged, unit.output, COMPLETE_MARKER)
        except OSError:
            if storage.read_text(storage.join(unit.output, COMPLETE_MARKER)) is None:
                raise
        return UnitResult(unit, "done", rec, problems)
    finally:
        if staged.exists():
            shutil.rmtree(staged, ignore_errors=True)
