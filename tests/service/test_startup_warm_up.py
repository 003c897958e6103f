"""The service compiles at start-up every numba kernel a recording needs (issue 14 item 8): the first
`record start` after an install must not block for seconds compiling while status goes unanswered.

Checked in a fresh process (other tests compile signatures too): after the service's warm-up alone, the
writer's own warm-up (what `record start` runs) adds no compiled signature to any codec kernel.
"""

from __future__ import annotations

import json
import subprocess
import sys

CHILD = """
import json
from bighand_capture.recording import codecs
from bighand_capture.service import factory

def signatures():
    return {name: sorted(map(str, obj.signatures)) for name, obj in sorted(vars(codecs).items())
            if hasattr(obj, "signatures") and hasattr(obj, "py_func")}

factory.warm_up_codecs()          # Service.start(), before READY
at_ready = signatures()
codecs.warm_up()                  # RecordingWriter.start(), at record start
print(json.dumps({"at_ready": at_ready, "after_record_start": signatures()}))
"""


def test_record_start_compiles_nothing_the_service_start_did_not() -> None:
    out = subprocess.run([sys.executable, "-c", CHILD], check=True, capture_output=True, text=True, timeout=300)
    got = json.loads(out.stdout.splitlines()[-1])
    assert any(got["at_ready"].values())  # kernels called by others (inlined helpers) have none of their own
    assert got["after_record_start"] == got["at_ready"]
