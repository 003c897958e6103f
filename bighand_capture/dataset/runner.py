"""Plan a dataset build into units, run them on a local process pool or on Ray, merge the manifest.

``plan(kind, files, out, ...)`` names one unit per output folder (refusing two inputs that would meet in
one); ``run(units, jobs=..., ray_address=...)`` runs them, calling back once per finished unit (the
progress bar and the per-file report of ``export`` and ``replay``); ``write_dataset_manifest`` merges
the units' markers into ``OUT/dataset.json``, sorted by folder: the same bytes for the same inputs
whatever the number of workers, their order or the backend.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from bighand_capture.dataset import storage
from bighand_capture.dataset.unit import Reannotation, UnitResult, WorkUnit, run_unit, staging_prefix
from bighand_capture.recording.export import COMPLETE_MARKER, ExportError

DATASET_MANIFEST = "dataset.json"
DATASET_FORMAT_VERSION = 1


class PlanError(ValueError):
    """The inputs cannot be built as asked (two inputs meet in one folder): the message names them."""


def _session_metadata(location: str) -> dict[str, str]:
    """The ``session`` metadata of a recording: locally as the reader finds it; remote through the
    summary's metadata index (fsspec range reads: the head and the tail of the file, not its chunks)."""
    path = storage.local_path(location)
    if path is not None:
        from bighand_capture.recording.reader import RecordingReader

        info = RecordingReader([path], rotated=False).read_session()
        return {"subject": info.subject, "session": info.session}
    from mcap.reader import SeekingReader

    with storage.open_source(location) as f:
        for m in SeekingReader(f).iter_metadata():
            if m.name == "session":
                return dict(m.metadata)
    raise ExportError(f"{location} has no 'session' metadata in its summary: not a finished bighand-capture "
                      "recording (recover it, or build it from a local copy)")


def folder_name(location: str) -> str:
    """``<subject>/<session>/<file stem>`` of a recording, from its session metadata (as ``export``)."""
    from bighand_capture.service.sessions import SessionError, validate_name

    from bighand_capture.recording.reader import RecordingError

    try:
        meta = _session_metadata(location)
    except ExportError:
        raise
    except (OSError, ValueError, RecordingError) as exc:
        raise ExportError(f"{location}: {exc}") from None
    try:
        subject = validate_name("subject", meta.get("subject", ""))
        session = validate_name("session", meta.get("session", ""))
    except SessionError as exc:
        raise ExportError(f"{location}: its session metadata cannot name an export folder ({exc})") from None
    stem = Path(location).stem
    return f"{subject}/{session}/{stem}"


def depth_frames(location: str) -> int | None:
    """Depth frames in a finished file, from its summary statistics (None when it has none)."""
    from mcap.reader import make_reader

    try:
        with storage.open_source(location) as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - a truncated or foreign file: unknown, the bar counts it as 0
        return None
    if summary is None or summary.statistics is None:
        return None
    counts = summary.statistics.channel_message_counts
    n = sum(counts.get(cid, 0) for cid, ch in summary.channels.items() if ch.topic == "/camera/depth/meta")
    return n or None


def _rotated_index(location: str) -> tuple[str, int]:
    """(``x`` stem of the set, index) of ``x.mcap`` (0) or ``x.0003.mcap`` (3)."""
    stem = Path(location).stem
    head, dot, index = stem.rpartition(".")
    if dot and len(index) == 4 and index.isdigit():
        return head, int(index)
    return stem, 0


def _sibling(location: str, name: str) -> str:
    return location[: len(location) - len(Path(location).name)] + name


def rotated_members(first: str) -> list[str]:
    """The files of the rotated set starting at ``first``, in order (x.mcap, x.0001.mcap, ... present)."""
    stem, _ = _rotated_index(first)
    out = [first]
    k = 1
    while storage.is_file(nxt := _sibling(first, f"{stem}.{k:04d}.mcap")):
        out.append(nxt)
        k += 1
    return out


def plan(kind: str, files: Sequence[str], out: str, *, include_invalid: bool = False,
         reannotation: Reannotation | None = None) -> list[WorkUnit]:
    """The units of a build, in the order of ``files``.

    ``export`` without re-annotation: one unit per file (the next file of its set read for its last
    annotations, as ``export`` does). ``replay`` or a re-annotated export: one unit per rotated set
    (a later file of a set whose first file is present is part of that set's unit). Raises PlanError
    naming the inputs that would be built into one folder.
    """
    reannotation = reannotation or Reannotation()
    whole_sets = kind == "replay" or reannotation.asked()
    units: list[WorkUnit] = []
    seen: set[str] = set()
    for f in files:
        stem, index = _rotated_index(f)
        first = _sibling(f, f"{stem}.mcap") if index else f
        if whole_sets and index and storage.is_file(first):
            f = first
        if whole_sets and f in seen:
            continue
        seen.add(f)
        folder = storage.join(out, *folder_name(f).split("/"))
        if whole_sets:
            members = rotated_members(f) if not _rotated_index(f)[1] else [f]
            units.append(WorkUnit(kind, f, folder, set_files=tuple(members), include_invalid=include_invalid,
                                  reannotation=reannotation, depth_frames=_sum_frames(members)))
        else:
            nxt = _sibling(f, f"{stem}.{index + 1:04d}.mcap")
            units.append(WorkUnit(kind, f, folder, next_file=nxt if storage.is_file(nxt) else None,
                                  include_invalid=include_invalid, depth_frames=depth_frames(f)))
    by_folder: dict[str, list[str]] = {}
    for u in units:
        by_folder.setdefault(u.output, []).append(u.source)
    clashes = [(d, fs) for d, fs in by_folder.items() if len(fs) > 1]
    if clashes:
        raise PlanError("input files would be exported to the same folder (same subject, session and file "
                        "name): " + "; ".join(f"{', '.join(fs)} -> {d}" for d, fs in clashes))
    return units


def _sum_frames(files: Sequence[str]) -> int | None:
    counts = [depth_frames(f) for f in files]
    return None if any(c is None for c in counts) else sum(c for c in counts if c)


def _staged_pngs(unit: WorkUnit) -> int:
    """Images written so far by a running local unit (its staging folders): the bar moves within a file."""
    final = storage.local_path(unit.output)
    if final is None or unit.kind != "export":
        return 0
    prefix = staging_prefix(unit.output)
    n = 0
    try:
        for e in os.scandir(final.parent):
            if e.name.startswith(prefix):
                n = max(n, sum(1 for x in os.scandir(e.path) if x.name.startswith("image_D")
                               and x.name.endswith(".png")))
    except FileNotFoundError:
        return 0
    return n


def run(units: Sequence[WorkUnit], *, jobs: int = 1, ray_address: str | None = None, use_ray: bool = False,
        on_result: Callable[[UnitResult], None] | None = None,
        on_progress: Callable[[int], None] | None = None) -> list[UnitResult]:
    """Run every unit; results in the order of ``units``. ``on_result`` is called as each one ends,
    ``on_progress`` with the depth frames done so far (finished units plus running local ones).

    Local: a process pool of ``jobs`` workers. Ray (``use_ray``): each unit a task of one CPU, on the
    cluster at ``ray_address`` (None: the one ``ray.init()`` finds or starts; a Ray already initialised
    in this process is used as it is and left running).
    """
    results: dict[int, UnitResult] = {}
    finished_frames = 0

    def finish(i: int, res: UnitResult) -> None:
        nonlocal finished_frames
        results[i] = res
        finished_frames += units[i].depth_frames or 0
        if on_result is not None:
            on_result(res)

    if use_ray:
        _run_ray(units, ray_address, finish, lambda: on_progress and on_progress(finished_frames))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_unit, u): i for i, u in enumerate(units)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=futures.__getitem__):
                    i = futures[fut]
                    try:
                        res = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker died: this file failed, the rest go on
                        res = UnitResult(units[i], "failed", error=f"worker failed: {exc!r}")
                    finish(i, res)
                if on_progress is not None:
                    on_progress(finished_frames + sum(_staged_pngs(units[futures[f]]) for f in pending))
    return [results[i] for i in range(len(units))]


def _run_ray(units: Sequence[WorkUnit], address: str | None, finish: Callable[[int, UnitResult], None],
             progress: Callable[[], Any]) -> None:
    try:
        import ray
    except ImportError:
        raise ExportError("--ray needs the ray package: pip install 'bighand-capture[ray]'") from None
    own = not ray.is_initialized()
    if own:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_unit)
        refs = {task.remote(u): i for i, u in enumerate(units)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                i = refs[ref]
                try:
                    res = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a lost worker or node: this file failed
                    res = UnitResult(units[i], "failed", error=f"ray task failed: {exc}")
                finish(i, res)
            progress()
    finally:
        if own:
            ray.shutdown()


def remove_stale_staging(units: Sequence[WorkUnit]) -> int:
    """Delete the staging folders a killed build left beside local output folders; returns how many."""
    import shutil

    n = 0
    for u in units:
        final = storage.local_path(u.output)
        if final is None or not final.parent.is_dir():
            continue
        prefix = staging_prefix(u.output)
        for e in os.scandir(final.parent):
            if e.name.startswith(prefix) and e.is_dir():
                shutil.rmtree(e.path, ignore_errors=True)
                n += 1
    return n


def _relative(out: str, folder: str) -> str:
    return folder[len(out.rstrip("/")):].lstrip("/").replace(os.sep, "/")


def write_dataset_manifest(out: str, kind: str, results: Sequence[UnitResult],
                           coverage: dict[str, Any] | None, coverage_note: str | None = None) -> dict[str, Any]:
    """``OUT/dataset.json``: every folder's source, counts and a hash of its marker; totals; coverage.

    Sorted by folder and free of times and worker names: the same inputs give the same bytes. A failed
    unit is listed under ``incomplete`` (the build is re-run to complete it).
    """
    import hashlib

    folders: dict[str, Any] = {}
    incomplete: dict[str, str] = {}
    totals: dict[str, int] = {"folders": 0, "frames": 0}
    left_out: dict[str, int] = {}
    for r in results:
        rel = _relative(out, r.unit.output)
        if r.record is None:
            incomplete[rel] = r.error or "failed"
            continue
        rec = r.record
        entry = {"source": rec["source"]["path"], "sha256": rec["source"]["sha256"], "frames": rec.get("frames", 0),
                 "marker_sha256": hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()}
        for key in ("left_out", "timing_unlocked", "annotated", "rejected", "reannotated"):
            if key in rec:
                entry[key] = rec[key]
        folders[rel] = entry
        totals["folders"] += 1
        totals["frames"] += int(rec.get("frames", 0))
        for k, v in rec.get("left_out", {}).items():
            left_out[k] = left_out.get(k, 0) + int(v)
    if left_out:
        totals["left_out"] = dict(sorted(left_out.items()))
    doc = {"format": "bighand-dataset", "format_version": DATASET_FORMAT_VERSION, "kind": kind,
           "marker": COMPLETE_MARKER, "folders": dict(sorted(folders.items())), "totals": totals,
           "incomplete": dict(sorted(incomplete.items())), "coverage": coverage}
    if coverage_note is not None:
        doc["coverage_note"] = coverage_note
    storage.write_text(storage.join(out, DATASET_MANIFEST), json.dumps(doc, indent=1, sort_keys=False) + "\n")
    return doc
