"""The dataset build on a local Ray instance (2 CPUs, no dashboard, shut down by the module): the same
bytes as the local pool, and a build whose driver is killed resumes to those bytes.

Skipped only when the ``ray`` extra is not installed (``pip install -e '.[dev,ray]'``; CI installs it).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from bighand_capture.cli.main import main as cli_main

from .builds import kill_after_completions, make_recordings, staging_left, tree

pytestmark = [pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the [ray] extra is not installed"),
              pytest.mark.timeout(600)]

#: a single-node instance on the loopback address (Ray otherwise binds the machine's network address),
#: and no usage report sent anywhere
RAY_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


@pytest.fixture(scope="module")
def ray_address() -> Iterator[str]:
    saved = {k: os.environ.get(k) for k in RAY_ENV}
    os.environ.update(RAY_ENV)  # before ray is imported: it reads them at import
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return make_recordings(tmp_path_factory.mktemp("rec"), n=5, n_frames=40)


@pytest.fixture(scope="module")
def local_reference(recordings: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert cli_main(["export", *map(str, recordings), "-o", str(out), "--jobs", "2"]) == 0
    return out


def test_ray_over_file_urls_gives_the_bytes_of_the_local_run(
        ray_address: str, recordings: list[Path], local_reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    urls = [f"file://{p}" for p in reversed(recordings)]
    assert cli_main(["export", *urls, "-o", f"file://{out}", "--ray"]) == 0
    assert tree(out) == tree(local_reference)
    assert not staging_left(out)


def test_a_ray_build_whose_driver_is_killed_resumes_to_the_same_bytes(
        ray_address: str, recordings: list[Path], local_reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    argv = [sys.executable, "-m", "bighand_capture.cli.main", "export", *map(str, recordings), "-o", str(out),
            "--ray", ray_address]
    assert kill_after_completions(argv, 1, env={**os.environ, **RAY_ENV}) == 1  # Ray then drops its tasks
    done_before = {str(p.parent.relative_to(out)) for p in out.rglob(".complete")}
    assert 1 <= len(done_before) < len(recordings)
    assert cli_main(["export", *map(str, recordings), "-o", str(out), "--ray"]) == 0
    assert tree(out) == tree(local_reference)
    assert not staging_left(out)
