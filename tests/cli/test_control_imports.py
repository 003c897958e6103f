"""A control command (here `mark`) loads only what it needs: no numpy, scipy, numba, IK or pipeline, which
took 1.5-2 s before the request left the client (the marker came that late after Enter)."""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("numpy", "scipy", "numba", "cv2", "bighand_capture.hand", "bighand_capture.service.pipeline",
         "bighand_capture.service.factory", "bighand_capture.recording")

PROBE = f"""
import json, sys
from bighand_capture.cli.main import main
code = main(sys.argv[1:])
print(json.dumps({{"code": code, "heavy": sorted(m for m in sys.modules if m.startswith({HEAVY!r}))}}))
"""


def _loaded(*argv: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120,
                         check=True).stdout
    return json.loads(out.splitlines()[-1])


def test_mark_and_record_load_no_heavy_module() -> None:
    for argv in (["mark", "--socket", "/nonexistent.sock", "x"], ["record", "stop", "--socket", "/nonexistent.sock"],
                 ["status", "--json", "--socket", "/nonexistent.sock"]):
        got = _loaded(*argv)
        assert got["code"] == 1  # no service there: the command ran, and failed
        assert got["heavy"] == [], argv


def test_the_full_parser_still_knows_every_command() -> None:
    from bighand_capture.cli.main import COMMAND_MODULE, build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMAND_MODULE)
