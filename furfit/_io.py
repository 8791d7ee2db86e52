"""Atomic file output and bounded, checked file input.

Output: write beside the target, flush, fsync, rename. A crash, SIGINT, SIGTERM or SIGHUP
part-way leaves the previous file (or no file) at the target path; SIGINT, SIGTERM and
SIGHUP also leave no partial file behind (they are turned into exceptions, see
:func:`terminate_raises`, and the temporary file is removed). Only SIGKILL or a power
cut can leave a ``.NAME.*.part`` file beside the target — never a half-written target.

Output folders (:func:`atomic_directory`) carry a marker file, :data:`MARKER`; an existing
folder without it that holds anything is refused unless forced, and the current folder, its
ancestors, the home folder and ``/`` are always refused (:func:`check_output_folder`).
Several companion files (a ``.fo`` and its skin, a PNG and its GIF) are committed together
or not at all (:func:`write_files_atomic`).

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
import re
import secrets
import shutil
import stat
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


#: Written into every folder :func:`atomic_directory` makes: a folder holding it is
#: furfit's own output and may be replaced by the next run writing there.
MARKER = ".furfit-output"
#: A hidden temporary left by a killed run (SIGKILL, power cut) is removed by a later
#: write beside it once it is this old and the process that made it is gone.
STALE_SECONDS = 10 * 60
#: Bytes of the target's name kept in a temporary's name: ``.NAME.XXXXXXXX.PID.part``
#: must fit the 255-byte name limit even for a legal 255-byte target name.
_TEMP_NAME_BYTES = 200
_NAME_MAX, _PATH_MAX = 255, 4096


def check_path_length(path: str | os.PathLike, *, what: str = "file") -> None:
    """:class:`InvalidInput` if a component of ``path`` is longer than 255 bytes or the
    whole path longer than 4096 (the kernel's ``ENAMETOOLONG``), before any system call."""
    raw = os.fsencode(path)
    if len(raw) > _PATH_MAX:
        raise InvalidInput(f"{what} path is {len(raw):,} bytes long, more than the {_PATH_MAX:,} the system allows: {os.fsdecode(raw[:60])}...")
    for part in raw.split(b"/"):
        if len(part) > _NAME_MAX:
            raise InvalidInput(f"{what} name {os.fsdecode(part[:40])}... is {len(part)} bytes long, more than the {_NAME_MAX} the system allows")


def _temp_prefix(target: Path) -> str:
    """``.NAME.`` with NAME cut to :data:`_TEMP_NAME_BYTES` (whole characters)."""
    name = target.name
    while len(os.fsencode(name)) > _TEMP_NAME_BYTES:
        name = name[:-1]
    return f".{name}."


def _temp_suffix(kind: str = "part") -> str:
    return f".{os.getpid()}.{kind}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: someone else's process
        return True
    return True


def remove_stale_temporaries(target: Path) -> list[Path]:
    """Remove the hidden temporaries (``.NAME.*.part``, ``.NAME.*.old``) of ``target``
    that a killed run left: older than :data:`STALE_SECONDS` and made by a process that no
    longer runs (or by an older furfit that did not record it). Returns what was removed;
    errors are ignored (another run may be removing them too)."""
    # exactly what mkstemp/mkdtemp (8 of [a-z0-9_]) and this module name: never a user's file
    pattern = re.compile(re.escape(_temp_prefix(target)) + r"[a-z0-9_]{8}(?:\.(\d+))?\.(?:part|old)")
    removed = []
    now = time.time()
    with contextlib.suppress(OSError):
        for entry in os.scandir(target.parent):
            match = pattern.fullmatch(entry.name)
            if match is None:
                continue
            pid = None if match.group(1) is None else int(match.group(1))
            try:
                old = now - entry.stat(follow_symlinks=False).st_mtime > STALE_SECONDS
            except OSError:
                continue
            if not old or (pid is not None and (pid == os.getpid() or _alive(pid))):
                continue
            path = Path(entry.path)
            with contextlib.suppress(OSError):
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(path)
                else:
                    path.unlink()
                removed.append(path)
    return removed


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


def check_output_file(path: str | os.PathLike) -> Path:
    """``path`` as a ``Path`` if a file can be written there: :class:`InvalidInput` for a
    missing, non-folder or unwritable folder, a folder at ``path`` or an over-long name."""
    path = Path(path)
    check_path_length(path, what="output")
    parent = path.parent
    if not parent.exists():
        raise InvalidInput(f"cannot write {path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise InvalidInput(f"cannot write {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise InvalidInput(f"cannot write {path}: folder {parent} is not writable")
    if path.is_dir():
        raise InvalidInput(f"cannot write {path}: it is a folder")
    return path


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
    check_output_file(target)
    remove_stale_temporaries(target)
    file_mode = _new_file_mode(target)
    tmp_name = None
    with terminate_raises():
        try:
            with _signals_held():  # a signal delivered on release lands inside the try
                fd, tmp_name = tempfile.mkstemp(prefix=_temp_prefix(target), suffix=_temp_suffix(), dir=target.parent)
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


def check_output_folder(path: str | os.PathLike, *, force: bool = False) -> Path:
    """``path`` as an absolute ``Path`` if :func:`atomic_directory` may replace it as a
    whole, else :class:`InvalidInput` saying why — call it before any slow work.

    Always refused (``force`` or not): ``/``, the home folder, the current folder and any
    folder containing it or the home folder. Refused unless ``force``: an existing folder
    that holds anything but lacks :data:`MARKER` (it was not written by furfit). Also
    refused: a file of that name, a missing, non-folder or unwritable parent, an
    unwritable existing folder, over-long names.
    """
    check_path_length(path, what="output folder")
    target = Path(os.path.abspath(os.fsdecode(path)))
    real = Path(os.path.realpath(target))
    home = None
    with contextlib.suppress(RuntimeError, KeyError):
        home = Path(os.path.realpath(Path.home()))
    cwd = Path(os.path.realpath(os.getcwd()))
    reason = None
    never = [("the root folder", Path(real.anchor)), ("the current folder or a folder containing it", cwd), ("the home folder or a folder containing it", home)]
    for what, folder in never:
        if folder is not None and (real == folder or real in folder.parents):
            reason = what
            break
    if reason is not None:
        raise InvalidInput(f"refusing to use {path} as the output folder: it is {reason}, and an output folder is replaced as a whole; name a new folder such as ./furfit-out")
    try:
        existing = target.stat()  # one look: another run may be swapping it right now
    except (FileNotFoundError, NotADirectoryError):  # NotADirectory: the parent is checked below
        existing = None
    except OSError as error:
        raise InvalidInput(f"cannot write folder {path}: {error.strerror or error}") from None
    if existing is not None and not stat.S_ISDIR(existing.st_mode):
        raise InvalidInput(f"cannot write folder {path}: a file of that name exists")
    parent = target.parent
    if not parent.exists():
        raise InvalidInput(f"cannot write folder {path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise InvalidInput(f"cannot write folder {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InvalidInput(f"cannot write folder {path}: folder {parent} is not writable")
    if existing is not None:
        # Asked twice: another process's swap can take the folder away between the calls.
        if not os.access(target, os.W_OK | os.X_OK) and target.exists() and not os.access(target, os.W_OK | os.X_OK):
            raise InvalidInput(f"cannot replace folder {path}: it is not writable")
        _refuse_foreign(target, path, force)
    return target


def _refuse_foreign(target: Path, shown, force: bool) -> None:
    """:class:`InvalidInput` if the folder ``target`` holds anything and lacks :data:`MARKER`."""
    if force or (target / MARKER).is_file():
        return
    try:
        entries = sorted(os.listdir(target))
    except FileNotFoundError:  # gone meanwhile: nothing to protect
        return
    except OSError as error:
        raise InvalidInput(f"cannot replace folder {shown}: {error.strerror or error}") from None
    if MARKER in entries:  # swapped in by another process between the two looks
        return
    if entries:
        example = ", ".join(repr(name) for name in entries[:2]) + (", …" if len(entries) > 2 else "")
        raise InvalidInput(
            f"output folder {shown} already holds {len(entries)} entr{'y' if len(entries) == 1 else 'ies'} furfit did not write ({example}), "
            "and an output folder is replaced as a whole; choose a new folder, or pass --force to replace it"
        )


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder`` itself (no lock file is left behind), so that
    two processes swapping outputs in one folder take turns; where the file system has no
    locks, nothing."""
    try:
        import fcntl

        fd = os.open(folder, os.O_RDONLY)
    except (ImportError, OSError):
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, force: bool = False) -> Iterator[Path]:
    """Build an output folder in a temporary sibling, then move it into place.

    Yields the temporary folder to fill. ``path`` must pass :func:`check_output_folder`
    (``force`` as there), checked on entry and again, under a lock on the parent, at the
    swap. On success an existing folder at ``path`` is replaced as a whole and the new one
    holds :data:`MARKER`; on failure (or SIGINT/SIGTERM/SIGHUP) it is left as it was and
    the temporary folder removed. Two processes replacing one folder at once take turns.
    """
    target = check_output_folder(path, force=force)
    parent = target.parent
    remove_stale_temporaries(target)
    umask = os.umask(0)
    os.umask(umask)
    tmp = None
    with terminate_raises():
        try:
            with _signals_held():
                tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(target), suffix=_temp_suffix(), dir=parent))
            yield tmp
            (tmp / MARKER).write_text(f"written by furfit; the next furfit run that writes here replaces this folder as a whole\n", encoding="utf-8")
            tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private
            with _signals_held():  # the swap is two renames: never stop between them
                old = None
                with _folder_lock(parent):
                    if target.is_dir():
                        _refuse_foreign(target, path, force)
                        old = Path(tempfile.mkdtemp(prefix=_temp_prefix(target), suffix=_temp_suffix("old"), dir=parent))
                        os.replace(target, old / "previous")
                    os.replace(tmp, target)
                if old is not None:
                    shutil.rmtree(old, ignore_errors=True)
            _fsync_folder(parent)
        except BaseException as error:
            if tmp is not None:
                with _signals_held():
                    shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(error, OSError) and (tmp is None or error.errno in _MEDIUM_ERRORS):
                raise _write_failed(target, error) from None
            raise


def _stage(target: Path, data: bytes, staged: list[str]) -> None:
    """Write ``data`` to a new hidden temporary beside ``target`` (its name appended to
    ``staged`` before anything can interrupt), with the target's mode, fsynced."""
    file_mode = _new_file_mode(target)
    with _signals_held():
        fd, name = tempfile.mkstemp(prefix=_temp_prefix(target), suffix=_temp_suffix(), dir=target.parent)
        staged.append(name)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fchmod(handle.fileno(), file_mode)
        os.fsync(handle.fileno())


def write_files_atomic(files: dict) -> None:
    """Write several companion files together or not at all: ``files`` maps each target
    path to its ``bytes`` (or ``str``, written as UTF-8).

    Every part is staged as a hidden ``.NAME.*.part`` beside its target and fsynced
    first; then all are renamed into place with signals held. On any failure before that
    the staged parts are removed and every target is as it was; should a rename fail
    part-way, the targets already replaced get their previous files back (kept as hard
    links until the end). Errors as :func:`atomic_write`.
    """
    targets = [Path(path) for path in files]
    if len({os.path.abspath(t) for t in targets}) != len(targets):
        raise ValueError("write_files_atomic: two entries name the same file")
    for target in targets:
        check_output_file(target)
        remove_stale_temporaries(target)
    staged: list[str] = []
    backups: dict[Path, str] = {}
    with terminate_raises():
        try:
            for target, data in zip(targets, files.values()):
                _stage(target, data.encode("utf-8") if isinstance(data, str) else data, staged)
            with _signals_held():
                for target in targets:
                    if target.exists():
                        backup = str(target.parent / f"{_temp_prefix(target)}{secrets.token_hex(4)}{_temp_suffix()}")
                        with contextlib.suppress(OSError):  # no hard links here: no restore
                            os.link(target, backup)
                            backups[target] = backup
                done = []
                try:
                    for target, part in zip(targets, staged):
                        os.replace(part, target)
                        done.append(target)
                except BaseException:
                    for target in done:  # put the previous files back
                        with contextlib.suppress(OSError):
                            if target in backups:
                                os.replace(backups.pop(target), target)
                            else:
                                target.unlink()
                    raise
                staged.clear()
                for folder in {t.parent for t in targets}:
                    _fsync_folder(folder)
        except BaseException as error:
            with _signals_held():
                for part in staged:
                    with contextlib.suppress(OSError):
                        os.unlink(part)
            if isinstance(error, OSError) and error.errno in _MEDIUM_ERRORS:
                raise _write_failed(targets[0] if len(targets) == 1 else Path(", ".join(map(str, targets))), error) from None
            raise
        finally:
            for backup in backups.values():
                with contextlib.suppress(OSError):
                    os.unlink(backup)


def check_readable(path: str | os.PathLike, *, what: str = "file") -> Path:
    """``path`` as a ``Path``, or :class:`InvalidInput` if it is missing, a folder, not a
    regular file (a FIFO would block the reader forever, ``/dev/zero`` never ends), not
    readable or has an over-long name; :class:`ResourceLimit` if it is larger than the
    ``file_bytes`` limit. ``what`` names the kind of file in the message (``"image"``)."""
    source = Path(os.fsdecode(path))  # str, bytes or os.PathLike
    check_path_length(source, what=what)
    try:
        info = source.stat()
    except FileNotFoundError:
        raise InvalidInput(f"{what} {source} does not exist") from None
    except OSError as error:
        raise InvalidInput(f"{what} {source} cannot be opened ({error.strerror or error})") from None
    if stat.S_ISDIR(info.st_mode):
        raise InvalidInput(f"{what} {source} is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        kind = "a FIFO (named pipe)" if stat.S_ISFIFO(info.st_mode) else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode) else "not a regular file"
        raise InvalidInput(f"{what} {source} is {kind}; furfit reads regular files only")
    if not os.access(source, os.R_OK):
        raise InvalidInput(f"{what} {source} is not readable (permission denied)")
    check_limit("file_bytes", info.st_size, what=str(source))
    return source


def read_bytes(path: str | os.PathLike, *, what: str = "file") -> bytes:
    """The whole file, after :func:`check_readable`; never more than the ``file_bytes``
    limit is read, even from a file that grows meanwhile."""
    source = check_readable(path, what=what)
    try:
        with open(source, "rb") as handle:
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
