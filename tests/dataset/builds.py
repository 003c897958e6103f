"""Small recordings for the dataset-build tests, and the whole-tree comparison they use."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1] / "recording"))
from helpers import write_session  # noqa: E402


def make_recordings(root: Path, n: int = 4, n_frames: int = 10) -> list[Path]:
    """``n`` recordings of two subjects (seeded) plus one rotated set of three files; all the files."""
    root.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(n):
        p = root / f"take{i}.mcap"
        write_session(p, n_frames=n_frames, seed=i, subject=f"s0{i % 2 + 1}", session_name="try")
        files.append(p)
    write_session(root / "long.mcap", n_frames=30, seed=99, subject="s03", session_name="long",
                  rotate_duration_s=0.2)
    rotated = sorted(root.glob("long*.mcap"))
    assert len(rotated) >= 2, rotated  # the writer rotated: the set's pairing across files is exercised
    return files + rotated


def tree(root: Path) -> dict[str, str]:
    """Every file under ``root`` by relative path: its SHA-256 (what "byte-identical" compares)."""
    out = {}
    for dirpath, _dirs, names in os.walk(root):
        for name in names:
            p = Path(dirpath, name)
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return dict(sorted(out.items()))


def staging_left(root: Path) -> list[str]:
    """Staging folders of unfinished units under ``root``."""
    return [str(p) for p in root.rglob("*.partial-*")]


def kill_after_completions(argv: list[str], n: int, env: dict[str, str] | None = None) -> int:
    """Run a build CLI in its own process group and SIGKILL the group once ``n`` files completed (its
    result lines, " -> "); returns the completions seen (n unless the build ended first)."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True, env=env)
    assert proc.stdout is not None
    completed = 0
    try:
        for line in proc.stdout:  # each file's first result line is its completion event
            completed += " -> " in line
            if completed == n:
                os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-build
                break
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    return completed
