"""Fitting a photo library on a Dask cluster (issue 20): :func:`fit_batch`.

Each photo is one Dask task that fits it with :func:`~furfit.fit.fit_photo` (the fitter
``furfit fit`` uses, with key ``jax.random.key(seed)``) and writes its results into
``OUTPUT/<name>/`` with the writer of ``furfit fit``, through
:func:`~furfit._io.atomic_directory`: the folder appears whole or not at all. The folder
also holds ``batch.json`` (the photo's content hash, the fit's options and its row of
the table), which is what makes a batch resumable: a photo whose folder is complete and
whose hash and options match is skipped on the next run (unless ``redo``).

The results table ``OUTPUT/results.csv`` and ``OUTPUT/results.jsonl`` (the same rows,
one JSON object a line; a skipped photo keeps the row of its earlier fit) is rewritten
whole and atomically as rows arrive (at most every few seconds) and when the batch ends,
however it ends: it is always a complete snapshot. Rows of earlier runs for photos this
run does not touch are kept.

Failures: a photo that cannot be read or fitted gets a row with its error and the batch
goes on; a worker that dies mid-photo (killed, out of memory) leaves at most a hidden
``.NAME.*.part`` folder, removed when a local batch ends or by the next batch, and Dask gives the task to another
worker (``distributed.scheduler.allowed-failures`` deaths, then the photo gets an error
row).

Workers: every worker runs its fits one at a time in one thread of its own (the fitter
thread), which keeps JAX's compiled functions (cached per process, so a worker compiles
a fit size once, not once per photo) and the GL context (current in one thread only).
A worker process enables JAX's persistent compilation cache as ``furfit fit`` does, for
a restarted or new worker to load the compiled fit (docs/fitting.md says how far that
works today). Photos are read by the workers: on a cluster of several machines, photo
and output paths must be on a file system all of them see.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Mapping, Sequence

from .._errors import CorruptFile, FurfitError, InvalidInput
from ._write import folder_names, write_fit

#: The table's files in the output folder.
TABLE_CSV, TABLE_JSONL = "results.csv", "results.jsonl"
#: The file in a photo's result folder that marks it complete for resuming.
MARKER = "batch.json"
#: What ``furfit fit`` writes into a photo's folder (besides :data:`MARKER`).
RESULT_FILES = ("fitted.json", "fitted.fts", "render.png", "compare.png", "loss.png")
#: Table columns before the fitted parameters, and after them.
LEADING_COLUMNS = ("photo", "name", "hash")
#: The coat stage's columns (empty where it did not run): its colours as the type set holds
#: them (× ``fur_colour``, the gain, as drawn), its structural values and its seconds.
COAT_COLUMNS = (
    *(f"{name}_{channel}" for name in ("root_colour", "tip_colour", "band_colour") for channel in "rgb"),
    "length_mean", "length_spread", "brightness_spread", "band_width", "coat_seconds",
)  # fmt: skip
TRAILING_COLUMNS = ("fur_colour_r", "fur_colour_g", "fur_colour_b", "skin_colour_r", "skin_colour_g", "skin_colour_b", "exposure", *COAT_COLUMNS, "loss", "result", "status", "seconds", "worker", "compiled", "error")
#: Row ``status`` values.
FITTED, SKIPPED, FAILED = "fitted", "skipped", "failed"
#: Seconds between rewrites of the table while the batch runs.
TABLE_INTERVAL = 5.0
#: How long to wait for a scheduler given by address.
CONNECT_TIMEOUT = "10s"


@dataclasses.dataclass(frozen=True)
class PhotoJob:
    """One photo's task: fit ``path`` with ``fit_photo(…, key=jax.random.key(seed),
    settings=settings, **options)`` and write ``output/name``."""

    path: str
    name: str
    output: str
    seed: int = 0
    options: Mapping = dataclasses.field(default_factory=dict)
    settings: object = None  # GeneratorSettings, or None for the fitter's default
    redo: bool = False

    def fingerprint(self) -> dict:
        """What must match for an earlier result to stand in for this fit."""
        settings = None if self.settings is None else repr(self.settings)
        return {"seed": self.seed, "options": dict(sorted(self.options.items())), "settings": settings}


def photo_hash(path: str | os.PathLike) -> str:
    """SHA-256 of the file's bytes, hex (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def completed_row(folder: Path, digest: str, fingerprint: dict) -> dict | None:
    """The stored row of ``folder`` when it holds a complete result for a photo of hash
    ``digest`` fitted as ``fingerprint``; ``None`` otherwise (missing, partial, another
    photo, other options, or an unreadable marker)."""
    if not all((folder / name).is_file() for name in RESULT_FILES):
        return None
    try:
        marker = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(marker, dict) or marker.get("hash") != digest or marker.get("fit") != fingerprint or not isinstance(marker.get("row"), dict):
        return None
    return marker["row"]


# ----------------------------------------------------------------------------- on a worker

_FITTER: concurrent.futures.ThreadPoolExecutor | None = None
_FITTER_LOCK = threading.Lock()


def _fitter_thread() -> concurrent.futures.ThreadPoolExecutor:
    """This process's one fitter thread, started on first use; it enables JAX's
    persistent compilation cache (as ``furfit fit`` does) before the first fit."""
    global _FITTER
    with _FITTER_LOCK:
        if _FITTER is None:
            from .._cli._fit import enable_compilation_cache

            _FITTER = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="furfit-fitter", initializer=enable_compilation_cache)
        return _FITTER


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def _compilations() -> int | None:
    """How many fit problems this process has compiled (the fitter's compiled-function
    cache), or ``None`` if the fitter no longer exposes it."""
    from ._problem import compiled_steps

    return compiled_steps.cache_info().misses


def fit_photo_job(job: PhotoJob) -> dict:
    """The Dask task: :func:`_run_job` in this worker's fitter thread. Returns the row."""
    return _fitter_thread().submit(_run_job, job, _worker_name()).result()


def _run_job(job: PhotoJob, worker: str) -> dict:
    t0 = time.perf_counter()
    row = {"photo": job.path, "name": job.name, "hash": None, "worker": worker}
    try:
        try:
            row["hash"] = photo_hash(job.path)
        except OSError as error:
            raise InvalidInput(f"photo {job.path} cannot be read ({error.strerror or error})") from None
        folder = Path(job.output) / job.name
        if not job.redo:
            stored = completed_row(folder, row["hash"], job.fingerprint())
            if stored is not None:
                return {**stored, "photo": job.path, "status": SKIPPED}
        before = _compilations()
        result, crop = _fit(job)
        compiled = None if before is None else _compilations() > before
        row.update(_result_columns(result), status=FITTED, compiled=compiled, error=None)
        row["seconds"] = time.perf_counter() - t0
        _write_result(folder, job, result, crop, row)
        return row
    except FurfitError as error:
        return {**row, "status": FAILED, "seconds": time.perf_counter() - t0, "error": str(error)}
    except Exception as error:  # a bug on one photo must not stop the library's batch
        return {**row, "status": FAILED, "seconds": time.perf_counter() - t0, "error": f"internal error: {type(error).__name__}: {error}"}


def _fit(job: PhotoJob):
    import jax

    from .._images import load_image
    from .._io import check_readable
    from ._fit import fit_photo
    from ._input import crop_image

    crop = crop_image(load_image(check_readable(job.path, what="photo"), min_size=16), None)
    result = fit_photo(crop, key=jax.random.key(job.seed), settings=job.settings, **job.options)
    return result, crop


def _write_result(folder: Path, job: PhotoJob, result, crop, row: dict) -> None:
    from .._io import atomic_directory, write_text_atomic

    with atomic_directory(folder) as staging:
        write_fit(staging, result, crop, seed=job.seed, source=job.path)
        marker = {"hash": row["hash"], "fit": job.fingerprint(), "row": row}
        write_text_atomic(staging / MARKER, json.dumps(marker, indent=2))


def _standard_deviations(result) -> dict:
    """Per-parameter standard deviations: the fitter's ``FitResult.sd`` where it has one,
    else the curliness regression's."""
    sd = getattr(result, "sd", None)
    if isinstance(sd, Mapping):
        return {name: _number(value) for name, value in sd.items()}
    regression = getattr(result, "curl_regression", None)
    return {"curliness": _number(regression[-1]["sd"])} if regression else {}


def _number(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _result_columns(result) -> dict:
    from ._space import FUR

    sd = _standard_deviations(result)
    names = tuple(dict.fromkeys((*FUR, *result.free)))
    columns = {}
    for name in names:
        columns[name] = _number(result.values[name])
        columns[f"{name}_sd"] = sd.get(name)
    for kind in ("fur_colour", "skin_colour"):
        for channel, value in zip("rgb", result.values[kind]):
            columns[f"{kind}_{channel}"] = _number(value)
    columns.update(exposure=_number(result.values["exposure"]), loss=_number(result.loss), result=result.result)
    coat = getattr(result, "coat", None)
    if coat is not None:
        for name in ("root_colour", "tip_colour", "band_colour"):
            columns.update({f"{name}_{channel}": _number(value) for channel, value in zip("rgb", getattr(coat, name))})
        columns.update({name: _number(getattr(coat, name)) for name in ("length_mean", "length_spread", "brightness_spread", "band_width")})
        columns["coat_seconds"] = _number((result.coat_fit or {}).get("seconds"))
    return columns


# ----------------------------------------------------------------------------- the table


def table_columns(rows: Sequence[dict]) -> list[str]:
    """The table's header: :data:`LEADING_COLUMNS`, each fitted parameter and its ``_sd``
    (in the order the rows give them), :data:`TRAILING_COLUMNS`."""
    fixed = set(LEADING_COLUMNS) | set(TRAILING_COLUMNS)
    middle = dict.fromkeys(key for row in rows for key in row if key not in fixed)
    return [*LEADING_COLUMNS, *middle, *TRAILING_COLUMNS]


def write_table(output: Path, rows: Sequence[dict]) -> None:
    """``results.csv`` and ``results.jsonl`` of ``rows`` (sorted by name), each replaced
    atomically."""
    from .._io import write_text_atomic

    rows = sorted(rows, key=lambda row: row["name"])
    columns = table_columns(rows)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: ("" if row.get(key) is None else row[key]) for key in columns} for row in rows)
    write_text_atomic(output / TABLE_CSV, text.getvalue())
    write_text_atomic(output / TABLE_JSONL, "".join(json.dumps({key: row.get(key) for key in columns}) + "\n" for row in rows))


def read_table(output: Path) -> list[dict]:
    """The rows of ``output/results.jsonl`` (none if it is missing); a line that is not
    a JSON object with a ``name`` raises :class:`~furfit.CorruptFile`."""
    path = Path(output) / TABLE_JSONL
    if not path.exists():
        return []
    rows = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or not isinstance(row.get("name"), str):
            raise CorruptFile(f"{path}: line {number} is not a results row; move the file away to rebuild the table")
        rows.append(row)
    return rows


def _remove_leftovers(output: Path, names: Sequence[str]) -> None:
    """Remove the staging folders (``.NAME.*.part``, ``.NAME.*.old``) a killed worker left."""
    prefixes = tuple(f".{name}." for name in names)
    for entry in output.iterdir():
        if entry.name.startswith(prefixes) and entry.name.endswith((".part", ".old")) and entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)


# ----------------------------------------------------------------------------- the client


@dataclasses.dataclass
class BatchSummary:
    """What a batch did: ``fitted``, ``skipped`` and ``failed`` photo counts, ``rows`` of
    this run (name -> row), ``seconds`` of wall time, ``workers`` the cluster had."""

    fitted: int
    skipped: int
    failed: int
    rows: dict
    seconds: float
    workers: int
    output: Path

    @property
    def photos_per_minute(self) -> float:
        """Fitted photos per minute of the batch's wall time (skipped ones not counted)."""
        return 60.0 * self.fitted / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict:
        return {
            "photos": len(self.rows), "fitted": self.fitted, "skipped": self.skipped, "failed": self.failed,
            "seconds": self.seconds, "photos_per_minute": self.photos_per_minute, "workers": self.workers,
            "output": str(self.output), "table": str(self.output / TABLE_CSV),
            "failures": {name: row["error"] for name, row in self.rows.items() if row["status"] == FAILED},
        }  # fmt: skip


def check_output(output: str | os.PathLike) -> Path:
    """``output`` as a ``Path`` to an output folder that exists or can be made; one-line
    :class:`~furfit.InvalidInput` otherwise (a file of that name, a missing parent)."""
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise InvalidInput(f"cannot write folder {output}: a file of that name exists")
    if not output.exists():
        if not output.parent.is_dir():
            raise InvalidInput(f"cannot write {output}: folder {output.parent} does not exist")
        try:
            output.mkdir()
        except OSError as error:
            raise InvalidInput(f"cannot make folder {output}: {error.strerror or error}") from None
    if not os.access(output, os.W_OK):
        raise InvalidInput(f"cannot write folder {output}: not writable")
    return output


@contextlib.contextmanager
def connect(scheduler=None, *, workers: int | None = None):
    """A ``distributed.Client``: to ``scheduler`` (an address, or a ``Client`` used as is),
    else to a new ``LocalCluster`` of ``workers`` single-threaded worker processes, closed
    on exit. An unreachable scheduler is a one-line :class:`~furfit.InvalidInput`."""
    from distributed import Client, LocalCluster

    if scheduler is not None and not isinstance(scheduler, str):
        yield scheduler
        return
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as error:
            reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise InvalidInput(f"cannot reach the Dask scheduler at {scheduler!r}: {reason}") from None
        with client:
            yield client
        return
    count = workers or 1
    import logging

    with LocalCluster(n_workers=count, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR) as cluster:
        with Client(cluster, set_as_default=False) as client:
            yield client


def fit_batch(
    photos: Sequence[str | os.PathLike],
    output: str | os.PathLike,
    *,
    scheduler=None,
    workers: int | None = None,
    redo: bool = False,
    seed: int = 0,
    settings=None,
    progress: Callable[[dict, dict], None] | None = None,
    **options,
) -> BatchSummary:
    """Fit every photo of ``photos`` (image paths) on a Dask cluster and write
    ``output/<name>/`` (as ``furfit fit``) and the results table (module docstring).

    ``scheduler``: a scheduler address or a ``distributed.Client``; without one a
    ``LocalCluster`` of ``workers`` (default 1) single-threaded worker processes is
    started and closed. ``redo``: refit photos whose results are complete. ``seed``: the
    fitter's key, ``jax.random.key(seed)`` for every photo (what ``furfit fit PHOTO
    --seed S`` uses); ``settings`` and ``options`` go to :func:`~furfit.fit.fit_photo`.
    ``progress(row, counts)`` is called for each photo done (``counts``: ``fitted``,
    ``skipped``, ``failed``, ``done``, ``total``, ``photos_per_minute``).

    On Ctrl-C (or SIGTERM) the pending photos are cancelled, the table is written with
    the rows so far and the interruption re-raised.
    """
    from .._io import check_readable
    from ._fit import FitOptions

    FitOptions(**options)  # bad options: one error now, not one per photo
    output = check_output(output)
    paths = [str(check_readable(path, what="photo").resolve()) for path in photos]
    if not paths:
        raise InvalidInput("no photos to fit")
    names = folder_names(paths)
    rows = {row["name"]: row for row in read_table(output)}
    _remove_leftovers(output, names)
    jobs = [PhotoJob(path=path, name=name, output=str(output.resolve()), seed=seed, options=dict(options), settings=settings, redo=redo) for path, name in zip(paths, names)]
    counts = dict(fitted=0, skipped=0, failed=0, done=0, total=len(jobs), photos_per_minute=0.0)
    done: dict[str, dict] = {}
    t0 = time.perf_counter()
    last_write = t0
    with connect(scheduler, workers=workers) as client:
        from distributed import as_completed

        worker_count = len(client.scheduler_info().get("workers", {}))
        futures = {client.submit(fit_photo_job, job, key=f"fit-{job.name}-{uuid.uuid4().hex[:8]}"): job for job in jobs}
        try:
            for future in as_completed(futures, loop=client.loop):
                job = futures[future]
                row = _row_of(future, job)
                done[job.name] = row
                # A skipped photo's row in the table stays the row of the fit in its folder.
                rows[job.name] = {**row, "status": FITTED} if row["status"] == SKIPPED else row
                counts[row["status"]] += 1
                counts["done"] += 1
                elapsed = time.perf_counter() - t0
                counts["photos_per_minute"] = 60.0 * counts["fitted"] / elapsed if elapsed > 0 else 0.0
                if progress is not None:
                    progress(row, dict(counts))
                if time.perf_counter() - last_write >= TABLE_INTERVAL:
                    write_table(output, list(rows.values()))
                    last_write = time.perf_counter()
        finally:
            for future in futures:
                if not future.done():
                    future.cancel()
            write_table(output, list(rows.values()))
    if scheduler is None:  # the local workers are gone: nothing can still be writing
        _remove_leftovers(output, names)
    return BatchSummary(fitted=counts["fitted"], skipped=counts["skipped"], failed=counts["failed"], rows=done, seconds=time.perf_counter() - t0, workers=worker_count, output=output)


def _row_of(future, job: PhotoJob) -> dict:
    """The task's row, or a failed row when the task itself failed (its worker died
    ``allowed-failures`` times, or the task could not run)."""
    if future.status == "finished":
        return future.result()
    error = future.exception()
    reason = str(error).strip().splitlines()[0] if str(error).strip() else ""
    return {"photo": job.path, "name": job.name, "hash": None, "status": FAILED, "worker": None, "seconds": None, "error": f"{type(error).__name__}: {reason}".rstrip(": ")}
