"""The job side of ``export`` and batch ``replay``: plan the units, run them, one bar, one line per file.

Both commands build a dataset folder by folder (bighand_capture/dataset): locally over a process pool
(``--jobs``, default the cores) or on Ray (``--ray [ADDRESS]``), inputs and output as paths or fsspec
URLs. A file that fails is reported and the others complete; the command then exits 1. Re-running the
same command redoes only the folders without a ``.complete`` marker.
"""

from __future__ import annotations

import argparse
import os
import textwrap
from collections.abc import Sequence
from typing import Any

from bighand_capture.cli.errors import CliError, UsageError


def add_job_options(p: argparse.ArgumentParser) -> None:
    """``--jobs N`` and ``--ray [ADDRESS]``, the same for every build command."""
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="parallel files on this machine (default: the cores, %(default)s here)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the files as tasks on a Ray cluster (pip install 'bighand-capture[ray]'): "
                        "ADDRESS as ray.init takes it (auto, ray://head:10001); without it, the cluster "
                        "RAY_ADDRESS names or a local one")


def inputs_of(args: argparse.Namespace, files: Sequence[str]) -> tuple[list[str], bool, str | None]:
    """The input locations, whether to use Ray and its address; usage errors for what cannot work.

    ``--ray FILE.mcap`` (the optional address took an input) gives the file back to the inputs.
    """
    from bighand_capture.dataset import storage

    locations = [str(f) for f in files]
    ray_address = args.ray
    if ray_address is not None and ray_address.endswith(".mcap"):
        locations.append(ray_address)
        ray_address = ""
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    for loc in locations:
        path = storage.local_path(loc)
        if path is not None and path.is_dir():
            raise UsageError(f"{loc} is a directory, not a file")
        try:
            found = storage.is_file(loc)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if not found:
            raise UsageError(f"{loc} does not exist")
    return locations, ray_address is not None, ray_address or None


def _wrapped(text: str, indent: str = "    ") -> list[str]:
    """A long message (an integrity report) as lines of at most 80 columns, broken between words."""
    return textwrap.wrap(text, 80, initial_indent=indent, subsequent_indent=indent + "  ",
                         break_long_words=False, break_on_hyphens=False)


def result_lines(res: Any) -> list[str]:
    """What one unit gave, one phrase per line (``res``: a ``dataset.unit.UnitResult``)."""
    u = res.unit
    if res.status == "failed":
        return [f"{u.source}: failed", *_wrapped(res.error or "")]
    out = [f"{u.source} -> {u.output}"]
    if res.status == "skipped":
        return [*out, "  already complete (same file), skipped"]
    rec = res.record or {}
    if u.kind == "replay":
        rej = ", ".join(f"{k} {v}" for k, v in rec.get("rejected", {}).items()) or "none"
        out.append(f"  {rec.get('frames', 0)} frames, {rec.get('annotated', 0)} annotated, rejected: {rej}")
    else:
        lo = rec.get("left_out", {})
        out.append(f"  {rec.get('frames', 0)} frames exported")
        if rec.get("timing_unlocked"):
            out.append(f"  {rec['timing_unlocked']} of them annotated while a clock model was still warming up")
        out.append(f"  left out: {lo.get('invalid_joints', 0)} with invalid joints, "
                   f"{lo.get('rejected_by_sync', 0)} rejected by sync,")
        out.append(f"            {lo.get('without_joints', 0)} without joints, "
                   f"{lo.get('without_annotation', 0)} without annotation")
    for problem in res.problems:
        out += _wrapped(f"warning: {problem}")
    return out


def run_build(kind: str, locations: list[str], out: str, *, jobs: int, use_ray: bool, ray_address: str | None,
              include_invalid: bool = False, reannotation: Any = None) -> dict[str, Any]:
    """Plan, run and report a build; returns the dataset manifest. CliError after it when a file failed."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskProgressColumn,
        TextColumn,
        TimeRemainingColumn,
    )

    from bighand_capture.dataset import runner, storage
    from bighand_capture.recording.export import ExportError

    out_path = storage.local_path(out)
    if out_path is not None and out_path.exists() and not out_path.is_dir():
        raise UsageError(f"-o {out} is a file: name a directory (it is created if missing)")
    try:
        units = runner.plan(kind, locations, out, include_invalid=include_invalid, reannotation=reannotation)
    except runner.PlanError as exc:
        raise UsageError(str(exc)) from None
    except (ExportError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    runner.remove_stale_staging(units)  # what a killed build left: its units are redone from scratch
    total = sum(u.depth_frames or 0 for u in units) or None
    failures: list[str] = []
    columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), MofNCompleteColumn(),
               TextColumn("frames"), TimeRemainingColumn())
    with Progress(*columns) as progress:
        task = progress.add_task(f"{kind} {len(units)} file(s)", total=total)

        def on_result(res: Any) -> None:
            if res.status == "failed":
                failures.append(f"{res.unit.source}: {res.error}")
            for line in result_lines(res):  # as each file ends: whole phrases, at any terminal width
                progress.console.print(line, soft_wrap=True, markup=False, highlight=False)

        results = runner.run(units, jobs=jobs, use_ray=use_ray, ray_address=ray_address, on_result=on_result,
                             on_progress=lambda n: progress.update(task, completed=n))
        progress.update(task, completed=total or 0)
    coverage, note = None, None
    if kind != "export":
        note = "replay outputs: run `bighand-capture coverage` or export them"
    elif failures:
        note = "not computed: some files failed"
    elif reannotation is not None and reannotation.asked():
        note = "not computed: re-annotated in the workers; export the replay outputs for their coverage"
    elif out_path is None or any(storage.local_path(x) is None for x in locations):
        note = "not computed: coverage reads local files (run `bighand-capture coverage` where they are)"
    else:
        from bighand_capture.protocol.exporting import write_export_manifests  # capture-protocol coverage

        local = sorted(p for x in locations if (p := storage.local_path(x)) is not None)  # any input order
        coverage = write_export_manifests(local, out_path)
    doc = runner.write_dataset_manifest(out, kind, results, coverage, note)
    if failures:
        raise CliError(f"{kind} failed for: " + "; ".join(failures))
    return doc
