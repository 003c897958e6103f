"""A recording attaches the hand model, calibration and config the pipeline runs with, not whatever the
files on disk say at record start; SIGHUP applies only the log level and the hand files."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest

from bighand_capture.cli.run import load_model_files
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from tests.e2e.conftest import DEMO, wait_for


def _attachments(path: Path) -> dict[str, bytes]:
    reader = RecordingReader(path)
    for _ in reader.iter_messages(["/session/markers"]):
        pass
    return dict(reader.attachments)


@pytest.fixture
def local_config(make_config, tmp_path: Path) -> Path:
    """The demo config with its own copies of the hand and calibration files (so the test may edit them)."""
    for name in ("hand.toml", "calibration.toml"):
        shutil.copy(DEMO / name, tmp_path / name)
    cfg = make_config(pace="fast", loop=True)
    cfg.write_text(cfg.read_text().replace(str(DEMO / "hand.toml"), str(tmp_path / "hand.toml"))
                   .replace(str(DEMO / "calibration.toml"), str(tmp_path / "calibration.toml")))
    return cfg


def _record(svc, session: str) -> Path:
    svc.handle({"cmd": "record.start", "subject": "s01", "session": session})
    wait_for(lambda: (svc.pipeline.status()["recording"].get("depth_frames") or 0) > 3, what="frames")
    return Path(svc.pipeline.stop_recording("test")["files"][0])


def test_attachments_are_the_files_in_use(local_config: Path, tmp_path: Path,
                                          caplog: pytest.LogCaptureFixture) -> None:
    config = load_config(local_config)
    _, loaded = run_checks(config)
    original = {n: (tmp_path / n).read_bytes() for n in ("hand.toml", "calibration.toml")}
    original["config.toml"] = local_config.read_bytes()
    built = build_service(config, loaded.shape, loaded.calibration, control=False)
    svc = built.service
    svc.start()
    try:
        # edited on disk but not reloaded: the pipeline still runs the old model and config
        (tmp_path / "hand.toml").write_bytes(original["hand.toml"] + b"\n# edited, not reloaded\n")
        edited_cfg = (original["config.toml"].decode().replace('log_level = "INFO"', 'log_level = "DEBUG"')
                      .replace(str(tmp_path / "rec"), str(tmp_path / "elsewhere")))
        local_config.write_text(edited_cfg)
        att = _attachments(_record(svc, "before-reload"))
        assert {n: att[n] for n in original} == original

        # SIGHUP: what run.py's reload does, then the model applies at the next record start
        def on_reload(new) -> None:
            shape, calibration, files = load_model_files(new)
            svc.pending_model, svc.pending_files = (shape, calibration), files

        svc.on_reload = on_reload
        with caplog.at_level(logging.WARNING):
            svc.reload()
            assert logging.getLogger().level == logging.DEBUG  # (caplog restores the level on exit)
        assert any("recording changed" in r.message and "restart" in r.message for r in caplog.records)
        assert svc.config.recording.directory == tmp_path / "rec"  # not moved without its checks
        att = _attachments(_record(svc, "after-reload"))
        assert att["hand.toml"] == (tmp_path / "hand.toml").read_bytes()  # the reloaded model's bytes
        assert att["config.toml"] == original["config.toml"]  # the pipeline still runs the start-up config
    finally:
        svc.shutdown()
        logging.getLogger().setLevel(logging.WARNING)


def test_load_model_files_names_a_broken_file(local_config: Path, tmp_path: Path) -> None:
    config = load_config(local_config)
    (tmp_path / "calibration.toml").write_text("this is = = not toml")
    with pytest.raises(ValueError, match="calibration.toml"):
        load_model_files(config)
