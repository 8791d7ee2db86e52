"""Atomic file output: write beside the target, flush, fsync, rename.

A crash, SIGINT or SIGTERM part-way leaves the previous file (or no file) at the target
path and no partial file behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import IO, Iterator

from ._errors import InvalidInput


def _check_parent(path: Path) -> None:
    parent = path.parent
    if not parent.exists():
        raise InvalidInput(f"cannot write {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InvalidInput(f"cannot write {path}: folder {parent} is not writable")
    if path.is_dir():
        raise InvalidInput(f"cannot write {path}: it is a folder")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success rename it over ``path``.

    Use as ``with atomic_write(p) as f: f.write(...)``. On any exception (including
    ``KeyboardInterrupt``) the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    target = Path(path)
    _check_parent(target)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as handle:
        handle.write(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as handle:
        handle.write(text)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Build an output folder in a temporary sibling, then move it into place.

    Yields the temporary folder to fill. On success an existing folder at ``path`` is
    replaced as a whole; on failure it is left as it was and the temporary folder removed.
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise InvalidInput(f"cannot write folder {target}: a file of that name exists")
    parent = target.parent
    if not parent.exists():
        raise InvalidInput(f"cannot write {target}: folder {parent} does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=parent))
    try:
        yield tmp
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=parent))
            os.replace(target, old / "previous")
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
