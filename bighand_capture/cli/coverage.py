"""`bighand-capture coverage`: the capture protocol's coverage of recordings, with plots and a manifest."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bighand_capture.cli.errors import CliError, UsageError

DESCRIPTION = """\
Recount the capture protocol's coverage (docs/PROTOCOL.md) from recordings' /hand/annotation: the 496
extremal-pose pairs, the 16 viewpoint regions (third person and egocentric), the per-dof angle
histograms. Prints a summary per subject and writes into DIR/<subject>/: transitions.png (32x32 heat
map), viewpoints.png, angles.png, embedding.png (63-D poses, PCA) and manifest.json (every number the
plots show, the missing pairs, per-session counts). A rotated set is counted once, whichever of its files
are named.
"""
EPILOG = """\
examples:
  bighand-capture coverage recordings/s01/*/*.mcap --out reports
  bighand-capture coverage take1.mcap --subject s01 --json
"""


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("coverage", help="protocol coverage of recordings: summary, PNG plots, manifest",
                              description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap")
    p.add_argument("--subject", help="count every file as this subject (default: each file's own)")
    p.add_argument("--out", type=Path, default=Path("coverage-report"), metavar="DIR",
                   help="where the plots and manifests go (default ./coverage-report)")
    p.add_argument("--json", action="store_true", help="print the manifests' summaries as one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bighand_capture.protocol.coverage import SubjectCoverage
    from bighand_capture.protocol.rebuild import RecordingCoverage, add_recording, recording_sets
    from bighand_capture.protocol.report import write_report
    from bighand_capture.recording.reader import RecordingError, RecordingReader

    for f in args.files:
        if not f.is_file():
            raise UsageError(f"{f} does not exist")
    by_subject: dict[str, tuple[SubjectCoverage, list[RecordingCoverage]]] = {}
    for paths in recording_sets(list(args.files)):
        try:
            subject = args.subject or RecordingReader(paths).read_session().subject or "unknown"
            cov, recs = by_subject.get(subject, (None, []))
            cov, rec = add_recording(cov, paths, keep_joints=True, subject=subject)
        except RecordingError as exc:
            raise CliError(str(exc)) from exc
        if any(r.session == rec.session for r in recs):
            raise CliError(f"{paths[0]}: session {rec.session!r} of {subject} is given twice (two different "
                           "recordings with one session name)")
        recs.append(rec)
        by_subject[subject] = (cov, recs)
    summaries = {}
    for subject, (cov, recs) in sorted(by_subject.items()):
        manifest = write_report(cov, recs, args.out / subject)
        summaries[subject] = manifest["summary"] | {"out": str(args.out / subject)}
        if not args.json:
            s = manifest["summary"]
            print(f"{subject}: {len(recs)} recording(s), {s['frames']} annotated frames ({s['held_frames']} at a held "
                  f"pose), {s['transitions']} transitions ({s['too_slow']} too slow)\n"
                  f"  pairs {s['pairs_done']}/{s['pairs_total']} ({len(manifest['missing_pairs'])} missing), "
                  f"regions {s['regions_filled']}/16 third person, {s['egocentric_regions_filled']}/16 egocentric, "
                  f"angle bins {s['angle_bins_filled']}/{s['angle_bins_total']}\n"
                  f"  plots and manifest.json in {args.out / subject}")
            for r in recs:
                for prob in r.problems:
                    print(f"  warning: {prob}")
    if args.json:
        print(json.dumps(summaries, indent=2))
    return 0
