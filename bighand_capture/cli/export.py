"""`bighand-capture export`: recordings -> the BigHand2.2M dataset layout."""

from __future__ import annotations

import argparse
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from bighand_capture.cli.errors import CliError, UsageError

DESCRIPTION = """\
Export annotated frames in the BigHand2.2M layout, one folder per input file (DIR/<stem>/):
image_D%08d.png (16-bit depth in mm), annotation.txt (image name then 63 floats: 21 joints x, y, z in
camera mm), intrinsics.txt (fx fy cx cy width height). Frames whose joints are not all valid are left
out unless --include-invalid. Resumable: finished folders are skipped, so re-run after an interruption.
Files are exported in parallel (--jobs).
"""
EPILOG = """\
examples:
  bighand-capture export s01.mcap s01.0001.mcap -o dataset/
  bighand-capture export recordings/*.mcap -o dataset/ --jobs 2
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export recordings to the BigHand2.2M layout",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    p.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="parallel files (default 2)",
    )
    p.add_argument(
        "--include-invalid",
        action="store_true",
        help="also export frames with invalid joints",
    )
    p.set_defaults(func=run)


def _depth_frames(path: Path) -> int | None:
    """Depth frames in a finished file, from its summary statistics (None when it has none)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - a truncated or foreign file: the bar is indeterminate
        return None
    if summary is None or summary.statistics is None:
        return None
    counts = summary.statistics.channel_message_counts
    n = sum(
        counts.get(cid, 0)
        for cid, ch in summary.channels.items()
        if ch.topic == "/camera/depth/meta"
    )
    return n or None


def _pngs_in(folder: Path) -> int:
    """Images exported so far into ``folder`` (temporary files excluded)."""
    try:
        return sum(
            1
            for e in os.scandir(folder)
            if e.name.startswith("image_D") and e.name.endswith(".png")
        )
    except FileNotFoundError:
        return 0


def run(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from bighand_capture.recording.export import export_file

    for f in args.files:
        if not f.is_file():
            raise UsageError(f"{f} does not exist")
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    stems = [f.stem for f in args.files]
    if len(set(stems)) != len(stems):
        raise UsageError(
            "two input files have the same name; their export folders would collide"
        )
    args.output.mkdir(parents=True, exist_ok=True)
    failures = []
    with Progress() as progress, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        # one bar per file, in frames: the workers write PNGs, this process counts them (no IPC)
        tasks = {
            f: progress.add_task(f.name, total=_depth_frames(f)) for f in args.files
        }
        futures = {
            pool.submit(export_file, f, args.output, args.include_invalid): f
            for f in args.files
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            running = {futures[fut] for fut in pending}
            for f in running:
                progress.update(tasks[f], completed=_pngs_in(args.output / f.stem))
            for fut in done:
                src = futures[fut]
                try:
                    r = fut.result()
                except Exception as exc:  # noqa: BLE001 - report every file, fail at the end
                    failures.append(f"{src}: {exc}")
                    progress.console.print(f"[red]{src}: failed: {exc}")
                else:
                    state = (
                        "already complete, skipped"
                        if r.skipped_existing
                        else (
                            f"{r.frames} frames; left out: {r.skipped_invalid} with invalid joints, "
                            f"{r.rejected} rejected by sync, {r.without_joints} without joints, "
                            f"{r.without_annotation} without annotation"
                            + (f"; {r.timing_unlocked} exported while a clock model was still warming up"
                               if r.timing_unlocked else "")
                        )
                    )
                    progress.console.print(f"{src} -> {r.folder}: {state}")
                    for p in r.problems:
                        progress.console.print(f"[yellow]  {p}")
                total = progress.tasks[tasks[src]].total or 1
                progress.update(tasks[src], total=total, completed=total)
    if failures:
        raise CliError("export failed for: " + "; ".join(failures))
    from bighand_capture.protocol.exporting import write_export_manifests  # capture-protocol coverage

    write_export_manifests(list(args.files), args.output)  # DIR/<stem>/coverage.json, DIR/coverage.json
    return 0
