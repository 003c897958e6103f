"""`bighand-capture export`: recordings -> the BigHand2.2M dataset layout."""

from __future__ import annotations

import argparse
import os
import textwrap
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from bighand_capture.cli.errors import CliError, UsageError, require_file

DESCRIPTION = """\
Export annotated frames in the BigHand2.2M layout, one folder per input file,
DIR/<subject>/<session>/<file stem>/ (subject and session from the file's metadata):
image_D%08d.png (16-bit depth in mm: cv2.imread(path, cv2.IMREAD_UNCHANGED)), annotation.txt (image
name then 63 floats: 21 joints x, y, z in camera mm), intrinsics.txt (fx fy cx cy width height),
frames.tsv (image -> depth sequence, capture time ns and UTC). Frames whose joints are not all valid are left
out unless --include-invalid. Resumable: a folder finished from the same file (same SHA-256, recorded in
its .complete) is skipped, so re-run after an interruption; a folder finished from a different file is
refused. Files are exported in parallel (--jobs).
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


def _wrapped(text: str, indent: str = "    ") -> list[str]:
    """A long message (an integrity report) as lines of at most 80 columns, broken between words."""
    return textwrap.wrap(text, 80, initial_indent=indent, subsequent_indent=indent + "  ",
                         break_long_words=False, break_on_hyphens=False)


def result_lines(r: Any) -> list[str]:
    """What one file's export gave, one phrase per line (``r``: an ``ExportResult``)."""
    out = [f"{r.source} -> {r.folder}"]
    if r.skipped_existing:
        return [*out, "  already complete (same file), skipped"]
    out.append(f"  {r.frames} frames exported")
    if r.timing_unlocked:
        out.append(f"  {r.timing_unlocked} of them annotated while a clock model was still warming up")
    out.append(f"  left out: {r.skipped_invalid} with invalid joints, {r.rejected} rejected by sync,")
    out.append(f"            {r.without_joints} without joints, {r.without_annotation} without annotation")
    for problem in r.problems:
        out += _wrapped(f"warning: {problem}")
    return out


def run(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from bighand_capture.recording.export import ExportError, export_file, export_folder

    for f in args.files:
        require_file(f)
    if args.output.exists() and not args.output.is_dir():
        raise UsageError(f"-o {args.output} is a file: name a directory (it is created if missing)")
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    folders: dict[Path, Path] = {}
    by_folder: dict[Path, list[Path]] = {}
    for f in args.files:
        try:
            folders[f] = export_folder(f, args.output)
        except ExportError as exc:
            raise CliError(str(exc)) from None
        by_folder.setdefault(folders[f], []).append(f)
    clashes = [(d, fs) for d, fs in by_folder.items() if len(fs) > 1]
    if clashes:
        raise UsageError(
            "input files would be exported to the same folder (same subject, session and file "
            "name): "
            + "; ".join(f"{', '.join(map(str, fs))} -> {d}" for d, fs in clashes)
        )
    failures: list[str] = []
    summary: list[str] = []  # printed after the bars: the bars first, then what each file gave
    with Progress() as progress, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        # one bar per file, in frames: the workers write PNGs, this process counts them (no IPC)
        tasks = {
            f: progress.add_task(f.name, total=_depth_frames(f)) for f in args.files
        }
        futures = {
            pool.submit(export_file, f, args.output, args.include_invalid, folders[f]): f
            for f in args.files
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            running = {futures[fut] for fut in pending}
            for f in running:
                progress.update(tasks[f], completed=_pngs_in(folders[f]))
            for fut in done:
                src = futures[fut]
                try:
                    summary += result_lines(fut.result())
                except Exception as exc:  # noqa: BLE001 - report every file, fail at the end
                    failures.append(f"{src}: {exc}")
                    summary += [f"{src}: failed", *_wrapped(str(exc))]
                total = progress.tasks[tasks[src]].total or 1
                progress.update(tasks[src], total=total, completed=total)
    # plain print, not the rich console: short lines, each phrase whole, at any terminal width
    print("\n".join(summary))
    if failures:
        raise CliError("export failed for: " + "; ".join(failures))
    from bighand_capture.protocol.exporting import write_export_manifests  # capture-protocol coverage

    write_export_manifests(list(args.files), args.output)  # DIR/<stem>/coverage.json, DIR/coverage.json
    return 0
