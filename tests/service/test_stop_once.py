"""One stop, one reason (issue 14 item 7): an operator's `record stop` racing the automatic stop after a
writer error neither stops the recording twice nor overwrites the error as its reason.

Deterministic: the recorder's close blocks until the test releases it (an event), so the second request
arrives while the first stop is provably in progress. The pipeline's threads are not started.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.service.pipeline import Pipeline
from bighand_capture.service.sessions import SessionInfo

ENOSPC = "write failed: [Errno 28] No space left on device"


class _Recorder:
    def __init__(self) -> None:
        self.error: str | None = None
        self.closes: list[str] = []
        self.in_close = threading.Event()
        self.release = threading.Event()

    def close(self, reason: str) -> dict[str, Any]:
        self.closes.append(reason)
        self.in_close.set()
        assert self.release.wait(30), "test never released close()"
        return {"stop_reason": reason}

    def put_log(self, *args: Any) -> bool:
        return True

    def status(self) -> dict[str, Any]:
        return {}


class _Source:
    name = "dev"


def _recording_pipeline() -> tuple[Pipeline, _Recorder]:
    rec = _Recorder()
    pipe = Pipeline([_Source()], _Source(), processor=None, recorder_factory=lambda s: rec)  # type: ignore[arg-type]
    pipe.start_recording(SessionInfo("s01", "t", "schemed", Path("."), 0, 0.0))
    return pipe, rec


def test_operator_stop_during_the_automatic_stop_answers_it_and_does_not_stop_again(
        caplog: pytest.LogCaptureFixture) -> None:
    pipe, rec = _recording_pipeline()
    rec.error = ENOSPC
    auto = threading.Thread(target=pipe.check_recorder)
    with caplog.at_level(logging.INFO, logger="bighand_capture.service.pipeline"):
        auto.start()
        try:
            assert rec.in_close.wait(10)  # the automatic stop is finishing the file
            answer = pipe.stop_recording("record stop")  # the operator's, meanwhile: answered at once
        finally:
            rec.release.set()
            auto.join(10)
    assert answer["stopping"] is True and answer["stop_reason"] == ENOSPC
    assert rec.closes == [ENOSPC]
    assert pipe.last_session is not None and pipe.last_session["stop_reason"] == ENOSPC
    assert [r.getMessage() for r in caplog.records if r.getMessage().startswith("recording stopped")] == [
        f"recording stopped ({ENOSPC}): None"]
    with pytest.raises(RuntimeError, match="not recording"):
        pipe.stop_recording("record stop")  # and once it is over, there is nothing left to stop


def test_a_failed_writer_is_the_reason_whoever_stops() -> None:
    pipe, rec = _recording_pipeline()
    rec.release.set()
    rec.error = ENOSPC  # failed, and the operator's stop comes before the automatic one
    summary = pipe.stop_recording("record stop")
    assert summary["stop_reason"] == ENOSPC and rec.closes == [ENOSPC]
    assert pipe.check_recorder() is None  # nothing left to stop: no second stop, no second event
    assert rec.closes == [ENOSPC]
