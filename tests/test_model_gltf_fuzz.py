"""Fuzzing skinned input (issue 19): damaged GLB bytes and damaged ``.fo`` rig lines either
load as a valid model or raise a FurfitError naming the file, never anything else."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _gltf_helpers import rod_glb
from _robust_fuzz import fuzz, mutate
from hypothesis import strategies as st

import furfit
from furfit.model import load_gltf, prepare_gltf, read_fo
from furfit.model._fo import fo_text


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("gltf-fuzz")


@pytest.fixture(scope="module")
def rod(folder):
    path = folder / "rod.glb"
    path.write_bytes(rod_glb())
    return path


def _checked(load, path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pygltflib warns about odd chunks before failing
        try:
            return load(path)
        except furfit.FurfitError as error:
            assert path.name in str(error) and "\n" not in str(error), error
            return None


@fuzz(150, st.data())
def test_fuzz_glb_bytes(folder, rod, data):
    path = folder / "fuzzed.glb"
    path.write_bytes(mutate(data.draw, rod.read_bytes(), header=20))
    read = _checked(load_gltf, path)
    if read is not None and read.rig is not None:
        assert np.isfinite(read.rig.weights).all() and np.allclose(read.rig.weights.sum(axis=1), 1.0, atol=1e-3)
        assert read.rig.joints.max() < read.rig.joint_count


test_fuzz_glb_bytes_long = test_fuzz_glb_bytes.long

TOKENS = ["nan", "inf", "-1", "0", "1", "2", "3", "7", "0.5", "1e39", "abc", "", "1.5"]


@pytest.fixture(scope="module")
def rod_lines(rod):
    return fo_text(prepare_gltf(rod)[0]).splitlines()


@fuzz(150, st.data())
def test_fuzz_fo_rig_lines(folder, rod_lines, data):
    lines = list(rod_lines)
    rig = [i for i, line in enumerate(lines) if line.split(" ", 1)[0] in ("#furfit", "#b", "#bn", "#br", "#j", "#a", "#k")]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.sampled_from(rig))
        operation = data.draw(st.sampled_from(["token", "delete", "duplicate", "truncate"]))
        if operation == "token":
            tokens = lines[i].split(" ")
            tokens[data.draw(st.integers(0, len(tokens) - 1))] = data.draw(st.sampled_from(TOKENS))
            lines[i] = " ".join(tokens)
        elif operation == "delete":
            lines[i] = ""
        elif operation == "duplicate":
            lines[i] = lines[i] + "\n" + lines[i]
        else:
            lines[i] = lines[i][: data.draw(st.integers(0, len(lines[i])))]
    path = folder / "fuzzed.fo"
    path.write_text("\n".join(lines), encoding="utf-8")
    loaded = _checked(lambda p: read_fo(p, load_skin=False)[0], path)
    if loaded is not None and loaded.rig is not None:
        rig_ = loaded.rig
        assert np.isfinite(rig_.joint_matrices(rig_.animations[0] if rig_.animations else None, 0.3)).all()


test_fuzz_fo_rig_lines_long = test_fuzz_fo_rig_lines.long
