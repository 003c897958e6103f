"""Where a dataset build reads and writes: local paths, or object-storage URLs through fsspec.

A location is a plain path (``/data/rec``, ``rec/s01.mcap``) or a URL with a scheme fsspec knows
(``file://``, ``memory://``, ``s3://`` with s3fs installed, ``gs://`` with gcsfs, ...). Local paths and
``file://`` URLs are used in place; anything else is fetched to a local scratch folder by the worker that
needs it (only its own files), and results are uploaded file by file, the marker last. The planning step
reads only the head and the summary of each remote file (``open_source``: fsspec files read by ranges).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import IO, Any

import fsspec


def is_url(location: str) -> bool:
    """True when ``location`` names a scheme (``memory://x``), False for a plain path."""
    return "://" in location


def local_path(location: str) -> Path | None:
    """The local path of ``location`` (a plain path or a ``file://`` URL), None for a remote URL."""
    if not is_url(location):
        return Path(location)
    if location.startswith("file://"):
        return Path(location[len("file://"):])
    return None


def filesystem(location: str) -> tuple[Any, str]:
    """The fsspec filesystem of a URL and the path inside it (ValueError naming an unknown scheme)."""
    try:
        return fsspec.core.url_to_fs(location)
    except (ValueError, ImportError) as exc:
        raise ValueError(f"{location}: no filesystem for this URL ({exc})") from None


def join(location: str, *parts: str) -> str:
    """``location``/``parts`` for a path or a URL (URLs always use ``/``)."""
    if is_url(location):
        return "/".join([location.rstrip("/"), *parts])
    return str(Path(location, *parts))


def exists(location: str) -> bool:
    """Whether a file or folder exists at ``location``."""
    path = local_path(location)
    if path is not None:
        return path.exists()
    fs, p = filesystem(location)
    return bool(fs.exists(p))


def is_file(location: str) -> bool:
    """Whether ``location`` is a file (not a folder, not missing)."""
    path = local_path(location)
    if path is not None:
        return path.is_file()
    fs, p = filesystem(location)
    return bool(fs.isfile(p))


def open_source(location: str) -> IO[bytes]:
    """A seekable binary file: local, or remote read by ranges (only the blocks a reader touches)."""
    path = local_path(location)
    if path is not None:
        return open(path, "rb")
    fs, p = filesystem(location)
    return fs.open(p, "rb", block_size=1 << 20, cache_type="readahead")


def read_text(location: str) -> str | None:
    """The text of a file, or None when it does not exist."""
    path = local_path(location)
    try:
        if path is not None:
            return path.read_text()
        fs, p = filesystem(location)
        with fs.open(p, "rb") as f:
            return f.read().decode()
    except FileNotFoundError:
        return None


def fetch(location: str, scratch: Path) -> Path:
    """A local path holding ``location``'s bytes: itself when local, else a copy made in ``scratch``."""
    path = local_path(location)
    if path is not None:
        return path
    fs, p = filesystem(location)
    scratch.mkdir(parents=True, exist_ok=True)
    target = scratch / p.rstrip("/").rsplit("/", 1)[-1]
    fs.get_file(p, str(target))
    return target


def mtime_ns(location: str) -> int | None:
    """Modification time of a file in ns when its storage keeps one (fsspec info may not say)."""
    path = local_path(location)
    if path is not None:
        return path.stat().st_mtime_ns
    fs, p = filesystem(location)
    info = fs.info(p)
    for key in ("mtime", "LastModified", "updated", "created"):
        value = info.get(key)
        if isinstance(value, (int, float)):
            return int(value * 1e9)
    return None


def publish(staged: Path, location: str, marker: str) -> None:
    """Make the finished folder ``staged`` appear at ``location``, its ``marker`` file last.

    Local: the folder is renamed into place (one atomic step on one filesystem; an unfinished folder
    already there, which has no marker, is removed first). Remote: an unfinished folder there is
    removed, every file is uploaded, then the marker: a folder without it is never taken as done.
    """
    path = local_path(location)
    if path is not None:
        if path.exists():
            shutil.rmtree(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staged, path)
        return
    fs, p = filesystem(location)
    if fs.exists(p):
        fs.rm(p, recursive=True)
    fs.makedirs(p, exist_ok=True)
    names = sorted(e.name for e in os.scandir(staged) if e.is_file())
    for name in [n for n in names if n != marker] + [marker]:
        fs.put_file(str(staged / name), f"{p}/{name}")
    shutil.rmtree(staged)


def write_text(location: str, text: str) -> None:
    """Write a text file at ``location``: locally through a temporary name and a rename."""
    path = local_path(location)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        return
    fs, p = filesystem(location)
    parent = p.rstrip("/").rsplit("/", 1)[0]
    fs.makedirs(parent, exist_ok=True)
    with fs.open(p, "wb") as f:
        f.write(text.encode())
