"""Atomic file output and bounded, checked file input.

Output: write beside the target, flush, fsync, rename. A crash, SIGINT, SIGTERM or SIGHUP
part-way leaves the previous file (or no file) at the target path; SIGINT, SIGTERM and
SIGHUP also leave no partial file behind (they are turned into exceptions, see
:func:`terminate_raises`, and the temporary file is removed). Only SIGKILL or a power
cut can leave a ``.NAME.*.part`` file beside the target — never a half-written target.

Input: :func:`read_bytes`, :func:`read_text` and :func:`read_zip` turn missing, unreadable,
oversized and malformed files into :class:`InvalidInput` / :class:`ResourceLimit` /
:class:`CorruptFile` naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import io
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
import zipfile
import zlib
from pathlib import Path
from typing import IO, Iterator

from ._errors import CorruptFile, InvalidInput, Terminated, WriteFailed, check_limit, limit

#: Signals that, by default, kill Python without clean-up; :func:`terminate_raises` turns
#: them into :class:`Terminated`. (SIGINT already raises ``KeyboardInterrupt``.)
_TERMINATING = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
#: Signals held back while a temporary file is created, swapped in or removed, so that
#: no interruption can fall between creating a temporary and knowing its name.
_HELD = (signal.SIGINT, *_TERMINATING)
#: errno values that mean "the output medium failed", wherever in a write they occur.
_MEDIUM_ERRORS = {errno.ENOSPC, errno.EROFS, errno.EIO, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def _redeliver_swallowed(unraisable, previous=None):
    """``sys.unraisablehook`` within :func:`terminate_raises`.

    A signal's exception raised while Python runs a garbage-collector callback,
    ``__del__`` or weakref callback (JAX registers a gc callback) is "ignored": printed and
    dropped, and the command would run on. Send the signal again a moment later, when
    that callback has returned, so the interruption lands in ordinary code.
    """
    error = unraisable.exc_value
    if isinstance(error, KeyboardInterrupt):
        signum = error.signum if isinstance(error, Terminated) else signal.SIGINT
        # The resending thread waits until this hook is about to return: a signal that
        # arrived while the hook itself runs would be swallowed again.
        hook_done = threading.Event()

        def resend():
            hook_done.wait()
            time.sleep(0.01)
            os.kill(os.getpid(), signum)

        threading.Thread(target=resend, daemon=True).start()
        hook_done.set()
        return
    (previous or sys.__unraisablehook__)(unraisable)


@contextlib.contextmanager
def terminate_raises() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated` in the main thread.

    Only signals still at their default action are changed (a handler the program set
    itself, or an ignored signal, is left alone), and the previous action is restored on
    exit; nested use is harmless. An interruption that Python would drop because it hit
    a garbage-collector callback or ``__del__`` is delivered again (see
    :func:`_redeliver_swallowed`). Outside the main thread this does nothing (Python
    runs signal handlers in the main thread only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    replaced = []
    for signum in _TERMINATING:
        if signal.getsignal(signum) is signal.SIG_DFL:
            signal.signal(signum, _raise_terminated)
            replaced.append(signum)
    hook = sys.unraisablehook
    if not isinstance(hook, functools.partial) or hook.func is not _redeliver_swallowed:  # not nested
        sys.unraisablehook = functools.partial(_redeliver_swallowed, previous=hook)
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for signum in replaced:
            signal.signal(signum, signal.SIG_DFL)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Delay SIGINT/SIGTERM/SIGHUP until the block ends (where the platform allows)."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _new_file_mode(target: Path) -> int:
    """The mode the target would get from ``open(target, "w")``: kept if it exists,
    else 0o666 less the umask (``mkstemp`` alone would make it private, 0o600)."""
    with contextlib.suppress(OSError):
        return target.stat().st_mode & 0o7777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable; some file systems cannot, which is harmless."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_failed(target: Path, error: OSError) -> WriteFailed:
    return WriteFailed(f"cannot write {target}: {error.strerror or error}; the previous file, if any, is unchanged")


def _check_parent(path: Path) -> None:
    parent = path.parent
    if not parent.exists():
        raise InvalidInput(f"cannot write {path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise InvalidInput(f"cannot write {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise InvalidInput(f"cannot write {path}: folder {parent} is not writable")
    if path.is_dir():
        raise InvalidInput(f"cannot write {path}: it is a folder")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success rename it over ``path``.

    Use as ``with atomic_write(p) as f: f.write(...)``. On any exception (including
    ``KeyboardInterrupt`` and, inside, SIGTERM/SIGHUP) the temporary file is removed and
    ``path`` is untouched. A failing medium (disk full, read-only, I/O error) raises
    :class:`WriteFailed`. The new file gets the old file's permissions, or the umask's.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    target = Path(path)
    _check_parent(target)
    file_mode = _new_file_mode(target)
    tmp_name = None
    with terminate_raises():
        try:
            with _signals_held():  # a signal delivered on release lands inside the try
                fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
                handle = os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {}))
            with handle:
                yield handle
                handle.flush()
                os.fchmod(handle.fileno(), file_mode)
                os.fsync(handle.fileno())
            os.replace(tmp_name, target)
            _fsync_folder(target.parent)
        except BaseException as error:
            if tmp_name is not None:
                with _signals_held(), contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp_name)
            if isinstance(error, OSError) and (tmp_name is None or error.errno in _MEDIUM_ERRORS):
                raise _write_failed(target, error) from None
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
    replaced as a whole; on failure (or SIGINT/SIGTERM/SIGHUP) it is left as it was and
    the temporary folder removed.
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise InvalidInput(f"cannot write folder {target}: a file of that name exists")
    parent = target.parent
    if not parent.is_dir():
        raise InvalidInput(f"cannot write {target}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InvalidInput(f"cannot write {target}: folder {parent} is not writable")
    umask = os.umask(0)
    os.umask(umask)
    tmp = None
    with terminate_raises():
        try:
            with _signals_held():
                tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=parent))
            yield tmp
            tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private
            with _signals_held():  # the swap is two renames: never stop between them
                if target.exists():
                    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=parent))
                    os.replace(target, old / "previous")
                    os.replace(tmp, target)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(tmp, target)
            _fsync_folder(parent)
        except BaseException as error:
            if tmp is not None:
                with _signals_held():
                    shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(error, OSError) and (tmp is None or error.errno in _MEDIUM_ERRORS):
                raise _write_failed(target, error) from None
            raise


def check_readable(path: str | os.PathLike, *, what: str = "file") -> Path:
    """``path`` as a ``Path``, or :class:`InvalidInput` if it is missing, a folder or not
    readable. ``what`` names the kind of file in the message (``"image"``, ``"mesh"``)."""
    source = Path(os.fsdecode(path))  # str, bytes or os.PathLike
    if not source.exists():
        raise InvalidInput(f"{what} {source} does not exist")
    if source.is_dir():
        raise InvalidInput(f"{what} {source} is a folder, not a file")
    if not os.access(source, os.R_OK):
        raise InvalidInput(f"{what} {source} is not readable (permission denied)")
    return source


def read_bytes(path: str | os.PathLike, *, what: str = "file") -> bytes:
    """The whole file, after :func:`check_readable` and the ``file_bytes`` limit."""
    source = check_readable(path, what=what)
    try:
        with open(source, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            check_limit("file_bytes", size, what=str(source))
            data = handle.read(limit("file_bytes") + 1)  # a growing file cannot outrun the bound
    except OSError as error:
        raise CorruptFile(f"{source}: cannot be read ({error.strerror or error})") from None
    check_limit("file_bytes", len(data), what=str(source))
    return data


def read_text(path: str | os.PathLike, *, what: str = "file") -> str:
    """The whole file decoded as UTF-8 (a leading BOM dropped); undecodable bytes raise
    :class:`CorruptFile` giving the line."""
    data = read_bytes(path, what=what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        raise CorruptFile(f"{path}: line {line} is not UTF-8 text (byte {error.start}); is this the right file?") from None


def read_zip(path: str | os.PathLike, *, what: str = "file") -> dict[str, bytes]:
    """Every member of the zip archive at ``path``, by name, checked and bounded.

    Not a zip, truncated, a bad checksum, encrypted or unsupported compression, a
    duplicated member name or a folder member: :class:`CorruptFile`. A member whose
    uncompressed size exceeds the ``zip_member_bytes`` limit (a "zip bomb"), or a total
    above ``file_bytes``: :class:`ResourceLimit`, before it is decompressed.
    """
    data = read_bytes(path, what=what)
    members: dict[str, bytes] = {}
    member_limit = limit("zip_member_bytes")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            infos = archive.infolist()
            for info in infos:  # every declared size first: refuse a bomb before inflating
                check_limit("zip_member_bytes", info.file_size, what=f"{path} member {info.filename!r}")
            check_limit("file_bytes", sum(info.file_size for info in infos), what=f"{path} (all members)")
            for info in infos:
                if info.filename in members:
                    raise CorruptFile(f"{path}: member {info.filename!r} appears twice")
                with archive.open(info) as member:
                    content = member.read(member_limit + 1)  # never trust the declared size alone
                check_limit("zip_member_bytes", len(content), what=f"{path} member {info.filename!r}")
                members[info.filename] = content
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError, RuntimeError) as error:
        if isinstance(error, InvalidInput | CorruptFile):  # our own checks (ResourceLimit is a ValueError)
            raise
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CorruptFile(f"{path}: not a readable zip archive ({reason})") from None
    return members
