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
"""

from __future__ import annotations

import functools
import hashlib
import re
from pathlib import Path
from typing import Callable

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


class PersistentStep:
    """``jax.jit(function)`` that, with a compile cache folder, is exported per argument
    signature (pytree structure, shapes and dtypes) under ``identity`` (what the function
    closes over, as text: the same identity and code must mean the same function) and
    loaded from there by later processes. Called like the function; not differentiable
    (the fit's steps are only ever called)."""

    def __init__(self, name: str, function: Callable, identity: str):
        self.name, self.identity = name, identity
        self.jitted = jax.jit(function)
        self._steps: dict = {}
        #: How each signature's step was obtained this process: "exported" or "loaded".
        self.sources: dict = {}

    def __call__(self, *args):
        folder = export_folder()
        if folder is None:
            return self.jitted(*args)
        leaves, treedef = jax.tree_util.tree_flatten(args)
        specs = [_spec(leaf) for leaf in leaves]
        signature = (str(treedef), tuple((tuple(s.shape), str(s.dtype)) for s in specs))
        step = self._steps.get(signature)
        if step is None:
            step = self._steps[signature] = self._step(folder, signature, jax.tree_util.tree_unflatten(treedef, specs))
        return step(*args)

    def _step(self, folder: Path, signature, specs) -> Callable:
        # The backend and x64 too: a cache folder shared by CPU and GPU runs keeps one step each.
        text = "\n".join((code_digest(), jax.default_backend(), str(jax.config.jax_enable_x64), self.name, self.identity, repr(signature)))
        path = folder / f"{self.name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}.jaxexport"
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

            folder.mkdir(parents=True, exist_ok=True)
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
