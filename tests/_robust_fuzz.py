"""Shared pieces of the robustness fuzz suites (``tests/test_robust_*.py``): the
hypothesis settings of the default and the slow run, and one way of damaging bytes."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

_QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much]
#: Slow twins run this many times the default cases, randomly (a new sample each run).
LONG_FACTOR = 20


def fuzz(examples: int, *strategies):
    """Decorator: ``body`` as a hypothesis test over ``strategies`` with ``examples``
    derandomised cases (the default run is reproducible); ``.long`` on the result is a
    ``slow``-marked twin with ``LONG_FACTOR`` times as many random cases. Assign it to a
    ``test_…_long`` name for pytest to collect it."""

    def wrap(body):
        quick = settings(max_examples=examples, deadline=None, derandomize=True, suppress_health_check=_QUIET)(given(*strategies)(body))
        long = settings(max_examples=examples * LONG_FACTOR, deadline=None, suppress_health_check=_QUIET)(given(*strategies)(body))
        quick.long = pytest.mark.slow(long)
        return quick

    return wrap


def mutate(draw, raw: bytes, *, header: int | None = None, inserts: list[bytes] | None = None, keep: bool = False) -> bytes:
    """``raw`` damaged one way, chosen with hypothesis's ``draw``: truncated, 1–8 bits
    flipped, a few bytes overwritten (within the first ``header`` bytes, where formats
    keep their sizes, if given), bytes inserted (from ``inserts``, else random), or,
    with ``keep``, left whole."""
    from hypothesis import strategies as st

    data = bytearray(raw)
    operation = draw(st.sampled_from(["truncate", "flip", "overwrite", "insert"] + (["none"] if keep else [])))
    if operation == "truncate":
        del data[draw(st.integers(0, len(data) - 1)) :]
    elif operation == "flip":
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif operation == "overwrite":
        at = draw(st.integers(0, len(data) - 1 if header is None else min(len(data) - 1, header)))
        patch = draw(st.binary(min_size=1, max_size=8))
        data[at : at + len(patch)] = patch
    elif operation == "insert":
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(st.binary(min_size=1, max_size=16) if inserts is None else st.sampled_from(inserts))
    return bytes(data)
