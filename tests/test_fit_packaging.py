"""The wheel (issue 17, packaging): built offline from a copy of the source, it carries every
file under furfit/render/glsl/ and data/, and a patch renders from the installed wheel
alone (a fresh process whose path holds only the wheel's files, not this checkout)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO

SHADERS = REPO / "furfit" / "render" / "glsl"
DATA = REPO / "data"


def _source_copy(where: Path) -> Path:
    """The files a wheel is built from, copied (building writes build/ and *.egg-info)."""
    source = where / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(REPO / "furfit", source / "furfit", ignore=lambda folder, names: skip(folder, names) | ({"data"} if Path(folder) == REPO / "furfit" else set()))
    shutil.copytree(DATA, source / "data", ignore=skip)
    return source


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    where = tmp_path_factory.mktemp("wheel")
    source = _source_copy(where)
    out = where / "dist"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(out), str(source)],
        capture_output=True, text=True, timeout=600,
    )
    assert built.returncode == 0, built.stderr[-2000:]
    (path,) = out.glob("furfit-*.whl")
    return path


def _shipped(folder: Path, prefix: str) -> set[str]:
    return {f"{prefix}/{p.relative_to(folder).as_posix()}" for p in folder.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def test_wheel_carries_every_shader_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = _shipped(SHADERS, "furfit/render/glsl") | _shipped(DATA, "furfit/data")
    assert {name for name in wanted if name.endswith((".vert", ".frag"))}, "the checkout has no shaders to check"
    assert wanted - names == set()


def test_a_patch_renders_from_the_installed_wheel(wheel, tmp_path):
    target = tmp_path / "site"
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=300,
    )
    assert installed.returncode == 0, installed.stderr[-2000:]
    script = (
        "import sys, furfit\n"
        "from pathlib import Path\n"
        "assert Path(furfit.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve()), furfit.__file__\n"
        "from furfit.model import FurParams, GeneratorSettings, generate_typeset, save_typeset\n"
        "save_typeset(generate_typeset(0, FurParams(0.7, 0.5, 0.3), settings=GeneratorSettings(size=32, max_hairs=40, shells=4)), 'p.fts')\n"
        "from furfit._cli import main\n"
        "sys.exit(main(['render', '--patch', 'p.fts', '--size', '24', '-o', 'p.png']))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target), "JAX_PLATFORMS": "cpu"}
    run = subprocess.run([sys.executable, "-c", script, str(target)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    from PIL import Image

    assert Image.open(tmp_path / "p.png").size == (24, 24)
