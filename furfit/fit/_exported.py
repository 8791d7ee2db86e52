"""Compiled steps kept between processes: each jitted step of a fit is exported
(``jax.export``) once per argument signature and serialized into the compile cache's
folder, so that a new process loads the step instead of tracing it again.

Why: JAX's persistent compile cache keeps the XLA executable, but a new process still
traces and lowers every function to find its cache key — for the fit's solver (optimistix
Levenberg–Marquardt, a forward-mode Jacobian through the soft renderer, under ``vmap``
over the starts) that tracing alone costs more than loading its executable. An exported
step is already lowered: the process deserializes it, and its compilation is then a hit
in the persistent cache. Without a compile cache folder (``FURFIT_NO_CACHE=1``, library
use without one) every step is an ordinary ``jax.jit``.

Loading a step is still work — XLA rebuilds the executable's thunks from the cache entry,
seconds for the solver — so :func:`prefetch` loads, on a thread of its own, every step an
earlier process exported for the same problem, while the fit's first stages run
(docs/fitting.md, "Where a fresh process spends its time").
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
import threading
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

#: Sub-folder of JAX's compile cache folder holding the serialized steps.
FOLDER = "furfit-exported"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A digest of furfit's Python sources and the JAX version: a serialized step is only
    reused by the code that made it (any edit to the package makes new ones)."""
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256(f"jax {jax.__version__}".encode())
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def export_folder() -> Path | None:
    """Where serialized steps live (inside JAX's compile cache folder), or ``None`` when
    the persistent compile cache is off."""
    folder = jax.config.jax_compilation_cache_dir
    if not folder or not jax.config.jax_enable_compilation_cache:
        return None
    return Path(folder) / FOLDER


def _spec(leaf) -> jax.ShapeDtypeStruct:
    if isinstance(leaf, jax.Array):  # a PRNG key's extended dtype included
        return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype)
    if isinstance(leaf, (np.ndarray, np.generic)):  # read, not copied to the device
        return jax.ShapeDtypeStruct(leaf.shape, jax.dtypes.canonicalize_dtype(leaf.dtype))
    leaf = jnp.asarray(leaf)
    return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype)


def _signature(treedef, specs) -> tuple:
    """What a step is exported per: the arguments' pytree structure, shapes and dtypes."""
    return (str(treedef), tuple((tuple(s.shape), str(s.dtype)) for s in specs))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:32]


#: Signatures of one step that :meth:`PersistentStep.prefetch` loads, the most recently used
#: first: a problem fitted with other options before keeps its files without costing every fit.
PREFETCH_SIGNATURES = 4


class PersistentStep:
    """``jax.jit(function)`` that, with a compile cache folder, is exported per argument
    signature (pytree structure, shapes and dtypes) under ``identity`` (what the function
    closes over, as text: the same identity and code must mean the same function) and
    loaded from there by later processes. Called like the function; not differentiable
    (the fit's steps are only ever called). Thread-safe: :meth:`prefetch` loads on another
    thread, and a call waits for a signature that is being loaded there."""

    def __init__(self, name: str, function: Callable, identity: str):
        self.name, self.identity = name, identity
        self.jitted = jax.jit(function)
        self._steps: dict = {}
        self._loading: dict = {}  # signature -> threading.Event, while prefetch loads it
        self._called: set = set()
        self._lock = threading.Lock()
        #: How each signature's step was obtained this process: "exported", "loaded" (when
        #: first called) or "prefetched" (loaded and compiled ahead of the call, :meth:`prefetch`).
        self.sources: dict = {}

    def __call__(self, *args):
        folder = export_folder()
        if folder is None:
            return self.jitted(*args)
        leaves, treedef = jax.tree_util.tree_flatten(args)
        specs = [_spec(leaf) for leaf in leaves]
        signature = _signature(treedef, specs)
        make = lambda: self._step(folder, signature, jax.tree_util.tree_unflatten(treedef, specs))  # noqa: E731
        step = self._obtain(signature, make) or self._obtain(signature, make)  # None: a prefetch of it failed
        if signature not in self._called:
            self._called.add(signature)
            with contextlib.suppress(OSError):  # most recently called: prefetched first
                os.utime(self._path(folder, signature))
        return step(*args)

    def _obtain(self, signature, make: Callable[[], Callable | None]) -> Callable | None:
        """The step of ``signature``, from ``make()`` once, by whichever thread asks first
        (the others wait for it); ``None`` if that thread's ``make`` gave none."""
        with self._lock:
            step, loading = self._steps.get(signature), self._loading.get(signature)
            mine = step is None and loading is None
            if mine:
                loading = self._loading[signature] = threading.Event()
        if not mine:
            if step is None:
                loading.wait()
            return self._steps.get(signature)
        try:
            step = make()
            if step is not None:
                self._steps[signature] = step
            return step
        finally:
            with self._lock:
                del self._loading[signature]
            loading.set()

    def _folder(self, folder: Path) -> Path:
        # The backend and x64 too: a cache folder shared by CPU and GPU runs keeps one step each.
        text = "\n".join((code_digest(), jax.default_backend(), str(jax.config.jax_enable_x64), self.name, self.identity))
        return folder / f"{self.name}-{_digest(text)}"

    def prefetch(self) -> None:
        """Load and compile (a hit in the compile cache) the signatures an earlier process
        exported for this step, up to :data:`PREFETCH_SIGNATURES`, so that their first call
        finds them ready. A file that does not load is left to the call."""
        folder = export_folder()
        if folder is None:
            return
        paths = sorted(self._folder(folder).glob("*.jaxexport"), key=lambda path: path.stat().st_mtime, reverse=True)
        for path in paths[:PREFETCH_SIGNATURES]:
            try:
                exported = jax.export.deserialize(bytearray(path.read_bytes()))
            except Exception:  # noqa: BLE001
                continue
            args = jax.tree_util.tree_unflatten(exported.in_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in exported.in_avals])[0]
            leaves, treedef = jax.tree_util.tree_flatten(args)
            signature = _signature(treedef, leaves)
            self._obtain(signature, lambda: self._compiled(signature, exported, args))

    def _compiled(self, signature, exported, args) -> Callable | None:
        """The step of ``exported``, lowered and compiled for ``args`` (JAX keeps the
        executable: a call with these shapes and dtypes runs it); ``None`` if that fails
        (the call then loads or exports it itself)."""
        try:
            step = self._jit(exported)
            step.lower(*args).compile()
        except Exception:  # noqa: BLE001
            return None
        self.sources[signature] = "prefetched"
        return step

    def _path(self, folder: Path, signature) -> Path:
        return self._folder(folder) / f"{_digest(repr(signature))}.jaxexport"

    def _step(self, folder: Path, signature, specs) -> Callable:
        path = self._path(folder, signature)
        if path.is_file():
            try:
                exported = jax.export.deserialize(bytearray(path.read_bytes()))
                self.sources[signature] = "loaded"
                return self._jit(exported)
            except Exception:  # a truncated or foreign file: export it again below  # noqa: BLE001
                pass
        try:
            exported = jax.export.export(self.jitted)(*specs)
        except ValueError:
            # A custom call without a cross-version guarantee (LAPACK's, in the solver's QR):
            # the digest pins the JAX version, so the check is not needed; lowered again only here.
            targets = sorted(set(re.findall(r"stablehlo\.custom_call @(\w+)", self.jitted.lower(*specs).as_text())))
            checks = [jax.export.DisabledSafetyCheck.custom_call(target) for target in targets]
            exported = jax.export.export(self.jitted, disabled_checks=checks)(*specs)
        try:
            from .._io import write_bytes_atomic

            path.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(path, bytes(exported.serialize()))
        except Exception:  # an unwritable cache only costs the next process a trace  # noqa: BLE001
            pass
        self.sources[signature] = "exported"
        return self._jit(exported)

    def _jit(self, exported) -> Callable:
        def call(*args):
            return exported.call(*args)

        call.__name__ = call.__qualname__ = self.name  # so that JAX's logs name the step
        return jax.jit(call)


def prefetch(steps: Sequence[PersistentStep]) -> threading.Thread | None:
    """Start a thread that runs :meth:`PersistentStep.prefetch` of each of ``steps`` in turn
    (put them in the order the fit first calls them); ``None`` without a compile cache
    folder or with several devices (the fit then commits a step's arguments to the device
    it runs on, which lowers to another compile-cache key than the prefetch's: it would
    compile the step afresh). Not a daemon: the interpreter finishes a load before it exits."""
    if export_folder() is None or jax.device_count() > 1:
        return None
    thread = threading.Thread(target=lambda: [step.prefetch() for step in steps], name="furfit-prefetch")
    thread.start()
    return thread


_MISS, _HIT = "/jax/compilation_cache/cache_misses", "/jax/compilation_cache/cache_hits"
_DURATIONS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_seconds",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_seconds",
    "/jax/core/compile/backend_compile_duration": "compile_or_load_seconds",
}


class CompileCount:
    """What this process compiles while the ``with`` block runs (``jax.monitoring``):
    ``cache_misses`` (XLA compilations the persistent cache did not have: new work),
    ``cache_hits`` (loaded from it), and the seconds spent tracing, lowering to MLIR and
    compiling or loading. The load-robust check that a warm process compiles nothing."""

    def __init__(self):
        self.counts = {"cache_misses": 0, "cache_hits": 0, **{name: 0.0 for name in _DURATIONS.values()}}

    def _event(self, event: str, **_):
        if event == _MISS:
            self.counts["cache_misses"] += 1
        elif event == _HIT:
            self.counts["cache_hits"] += 1

    def _duration(self, event: str, seconds: float, **_):
        if event in _DURATIONS:
            self.counts[_DURATIONS[event]] += seconds

    def __enter__(self) -> "CompileCount":
        jax.monitoring.register_event_listener(self._event)
        jax.monitoring.register_event_duration_secs_listener(self._duration)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_listener(self._event)
        jax.monitoring.unregister_event_duration_listener(self._duration)

    def as_dict(self) -> dict:
        return {name: (round(value, 3) if isinstance(value, float) else value) for name, value in self.counts.items()}
