"""`bighand-capture export`: recordings -> the BigHand2.2M dataset layout."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from bighand_capture.cli.build import add_job_options, inputs_of, run_build
from bighand_capture.service.config import SYNC_MODES

DESCRIPTION = """\
Export annotated frames in the BigHand2.2M layout, one folder per input file,
DIR/<subject>/<session>/<file stem>/ (subject and session from the file's metadata):
image_D%08d.png (16-bit depth in mm: cv2.imread(path, cv2.IMREAD_UNCHANGED)), annotation.txt (image
name then 63 floats: 21 joints x, y, z in camera mm), intrinsics.txt (fx fy cx cy width height),
frames.tsv (image -> depth sequence, capture time ns and UTC). Frames whose joints are not all valid are left
out unless --include-invalid. Resumable: a folder finished from the same file (same SHA-256, recorded in
its .complete) is skipped, so re-run after an interruption; a folder finished from a different file is
refused. Files are exported in parallel (--jobs, default the cores) or on a Ray cluster (--ray); inputs
and DIR may be fsspec URLs (memory://, s3:// with s3fs, ...). Each folder is built aside and renamed into
place with its .complete (every file's SHA-256) last; DIR/dataset.json merges them (docs/DATASET.md).
With --hand/--calibration/--config/--sync-mode each rotated set is re-annotated first (as `replay`).
"""
EPILOG = """\
examples:
  bighand-capture export s01.mcap s01.0001.mcap -o dataset/
  bighand-capture export recordings/*.mcap -o dataset/ --jobs 2
  bighand-capture export recordings/*.mcap -o dataset-v2/ --hand s07-v2.toml --ray auto
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export recordings to the BigHand2.2M layout",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="recordings: paths or fsspec URLs")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="the dataset folder: a path or a URL")
    add_job_options(p)
    p.add_argument(
        "--include-invalid",
        action="store_true",
        help="also export frames with invalid joints",
    )
    p.add_argument("--hand", metavar="FILE", help="re-annotate with this hand-shape file before exporting")
    p.add_argument("--calibration", metavar="FILE", help="re-annotate with this calibration before exporting")
    p.add_argument("--config", metavar="PATH", help="re-annotate with this service config (tracker/camera/sync)")
    p.add_argument("--sync-mode", choices=SYNC_MODES, help="re-annotate with this synchroniser mode")
    p.set_defaults(func=run)


def _depth_frames(path: Path) -> int | None:
    """Depth frames in a finished file, from its summary statistics (None when it has none)."""
    from bighand_capture.dataset.runner import depth_frames

    return depth_frames(str(path))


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
    from bighand_capture.dataset.unit import Reannotation

    locations, use_ray, address = inputs_of(args, args.files)
    reannotation = Reannotation(hand=args.hand, calibration=args.calibration, config=args.config,
                                sync_mode=args.sync_mode)
    run_build("export", locations, args.output, jobs=args.jobs, use_ray=use_ray, ray_address=address,
              include_invalid=args.include_invalid, reannotation=reannotation)
    return 0
