"""Where a campaign's files go: checked before the first sample, written whole, never lost.

A campaign of hours must not run to its end and then fail to write its result: every
output path (``--json``, ``--checkpoint``, a study's ``--db``) is checked before anything
runs (``check_writable``: a configuration error, exit 2, naming the path). A write can
still fail at the end (a disk filled up meanwhile): ``save_text`` then writes the same
bytes to a fallback - beside the checkpoint, else in the temporary folder - and says
where. Every write goes through a temporary file in the same folder, fsync and rename
(``write_atomic``), and the temporary file is removed whatever fails.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from mfrl.protocol.errors import ConfigError

MIN_FREE_BYTES = 1 << 20  # a folder with less free space than this cannot take a result


def check_writable(path: str | Path, option: str) -> None:
    """Raise a ConfigError naming ``option`` and ``path`` unless a file can be written at ``path``."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder, not a file", key=option)
    folder = _existing_ancestor(path.parent)
    if not folder.is_dir():
        raise ConfigError(f"{option} {path}: {folder} is not a folder", key=option)
    try:  # (in the nearest folder that exists: the others are made when the file is written)
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"{option} {path}: cannot write there ({e.strerror or e})", key=option) from None
    st = os.statvfs(folder)
    if st.f_bavail * st.f_frsize < MIN_FREE_BYTES:
        raise ConfigError(f"{option} {path}: the file system is full ({st.f_bavail * st.f_frsize} bytes free)",
                          key=option)


def _existing_ancestor(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` at ``path`` whole or not at all (temporary file, fsync, rename); raise OSError.

    Killed at any moment, ``path`` holds either what it held before or ``data``; no temporary
    file is left by a write that fails (a killed process leaves one, which the next write
    of the same path replaces).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")  # one writer per path
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # pragma: no cover - a folder that cannot be opened (not on Linux)
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_text(text: str, path: str | Path, beside: str | Path | None = None) -> tuple[Path, OSError | None]:
    """Write ``text`` at ``path``; if that fails, at a fallback (in ``beside``'s folder, else the
    temporary folder). Return where it was written and the error of the first try (None: at ``path``)."""
    path = Path(path)
    data = text.encode()
    try:
        write_atomic(path, data)
        return path, None
    except OSError as first:
        error = first
    name = f"{path.stem}-{os.getpid()}{path.suffix}"
    folders = ([Path(beside).parent] if beside is not None else []) + [Path(tempfile.gettempdir())]
    for folder in folders:
        fallback = folder / name
        try:
            write_atomic(fallback, data)
            return fallback, error
        except OSError:
            continue
    raise error
