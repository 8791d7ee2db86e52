"""Resource bounds end to end (issue 9): a small hostile file or an extreme option must
be refused with a clear ResourceLimit before memory is spent. The checks run the CLI in
a subprocess whose address space is capped (RLIMIT_AS), so a missing bound shows up as
a MemoryError (exit 1) instead of exhausting the shared machine."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from make_fuzz_corpus import CORPUS, zip_bytes, zip_members

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAP = 3 << 30  # bytes of address space: numpy, Pillow and JAX on the CPU start in well under this


# The child caps itself (no preexec_fn: forking a process that has JAX loaded warns).
_CAPPED = "import resource, runpy, sys; resource.setrlimit(resource.RLIMIT_AS, ({cap}, {cap})); sys.argv[0] = 'furfit'; runpy.run_module('furfit', run_name='__main__')"


def _capped_cli(*argv, timeout=120) -> subprocess.CompletedProcess:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "FURFIT_NO_GL": "1"}
    command = [sys.executable, "-c", _CAPPED.format(cap=CAP), *map(str, argv)]
    return subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def _png(height: int, width: int, value: int) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.full((height, width, 3), value, np.uint8)).save(buffer, format="PNG", compress_level=9)
    return buffer.getvalue()


@pytest.mark.slow
def test_capped_interpreter_runs_a_small_command():
    """The cap itself leaves room for a normal command (so a failure below is the bound)."""
    result = _capped_cli("inspect", CORPUS / "typeset-valid.fts", "--json")
    assert result.returncode == 0, result.stderr


def test_typeset_that_decodes_to_gigabytes_is_refused(tmp_path):
    """A 7.5 MB .fts whose manifest says 256 shells of 2048² (all-zero PNGs compress to
    12 KB each) decodes to 6.4 GB of maps; the reader must refuse it from the manifest."""
    from furfit.model._typeset import layer_names

    members = zip_members((CORPUS / "typeset-valid.fts").read_bytes())
    manifest = json.loads(members["manifest.json"])
    shells, size = 256, 2048
    manifest["settings"].update(shells=shells, size=size)
    manifest["layers"] = layer_names(shells)
    fin_height = manifest["settings"]["fin_height"]
    empty, up = _png(size, size, 0), _png(size, size, 128)
    bomb = {"manifest.json": json.dumps(manifest).encode(), "fin.png": _png(fin_height, size, 0), "fin_normals.png": _png(fin_height, size, 128)}
    bomb.update({name: empty for name in manifest["layers"]["shells"]})
    bomb.update({name: up for name in manifest["layers"]["normals"]})
    path = tmp_path / "bomb.fts"
    path.write_bytes(zip_bytes(bomb, compression=zipfile.ZIP_STORED))
    assert path.stat().st_size < 10 << 20
    result = _capped_cli("inspect", path)
    assert result.returncode == 2, result.stderr
    assert "MemoryError" not in result.stderr and "limit" in result.stderr, result.stderr


@pytest.mark.parametrize(
    "sizes",
    [("--shells", "256", "--size", "4096"), pytest.param(("--shells", "16", "--size", "4096"), marks=pytest.mark.slow)],
    ids=["256x4096", "16x4096"],
)
def test_generate_refuses_maps_beyond_the_bound(tmp_path, sizes):
    """The parser allows up to 256 shells of 4096² (25 GB of maps); the generator must
    refuse what exceeds the typeset_texels bound at once, writing nothing."""
    result = _capped_cli("generate", "--preset", "rabbit", *sizes, "-o", tmp_path / "huge.fts")
    assert result.returncode == 2, result.stderr
    assert "limit" in result.stderr and "MemoryError" not in result.stderr, result.stderr
    assert list(tmp_path.iterdir()) == []
