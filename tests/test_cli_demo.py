"""furfit demo: the derived fur types, bad input, the window under Xvfb and the fallback to
a GIF and PNG where no window opens (with ``--preset``: no fit), and (slow) the whole run
headless."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from furfit._cli import main
from furfit._cli._demo import variant_params
from furfit.model import FurParams

REPO = Path(__file__).resolve().parent.parent


def test_variant_types_follow_the_thesis_rabbit():
    body = FurParams(density=0.8, thickness=0.6, curliness=0.3)
    tail, ears = variant_params(body)
    # Tail: equally dense, thinner and curlier; inner ears: sparser and finer (ch. 4.1).
    assert tail.density == pytest.approx(0.8) and tail.thickness < 0.6 and tail.curliness > 0.3
    assert ears.density < 0.8 and ears.thickness < 0.6
    for params in (tail, ears):
        assert all(0.0 <= value <= 1.0 for value in params.as_dict().values())


def test_bad_photo_is_one_line_and_writes_nothing(tmp_path, capsys):
    photo = tmp_path / "not-an-image.png"
    photo.write_bytes(b"hello")
    out = tmp_path / "demo"
    assert main(["demo", "--photo", str(photo), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not-an-image.png" in err
    assert not out.exists()


@pytest.mark.slow
def test_demo_headless_writes_the_gif_and_png_it_names(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "4", "--size", "160x120", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("gif", "png", "model"):
        assert (tmp_path / "demo" / result[key].split("/")[-1]).stat().st_size > 0
    for name in ("fitted.json", "fitted.fts", "tail.fts", "ears.fts", "compare.png"):
        assert (out / name).stat().st_size > 0
    assert 0.0 <= result["density"] <= 1.0


# --- a window (Xvfb) or none ---------------------------------------------------------------


@pytest.fixture(scope="module")
def xvfb_display():
    """A private Xvfb display (":N"), or skip where Xvfb is not installed (.ci/run installs it)."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb); the window tests need a display")
    read, write = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                              pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()  # Xvfb writes the display number once it accepts clients
    if not number:
        server.kill()
        pytest.fail("Xvfb did not start")
    yield f":{number}"
    server.terminate()
    server.wait(timeout=10)


DEMO = ["demo", "--preset", "rabbit", "--frames", "2", "--size", "64x48", "--json"]


def _demo_process(out, display, *extra):
    """``furfit demo`` in a fresh process on ``display``: pyglet keeps the first display it
    connects to for the life of a process, so each display gets its own."""
    env = {**os.environ, "DISPLAY": display, "PYTHONPATH": str(REPO)}
    env.pop("WAYLAND_DISPLAY", None)
    done = subprocess.run([sys.executable, "-m", "furfit", *DEMO, "--out", str(out), *extra], env=env, capture_output=True, text=True, timeout=600)
    return done.returncode, (json.loads(done.stdout) if done.returncode == 0 else None), done.stderr


def test_demo_opens_the_viewer_where_a_display_is(xvfb_display, tmp_path):
    """The issue's failure: a headless EGL context made before the window hid the window's
    GLX context ("glXGetCurrentContext: cannot detect OpenGL context")."""
    out = tmp_path / "demo"
    code, result, err = _demo_process(out, xvfb_display, "--view-frames", "3")
    assert code == 0, err
    assert result["window"] is True and result["no_window_reason"] is None
    assert result["viewer"]["frames"] == 3 and "llvmpipe" in result["viewer"]["renderer"].lower()
    assert "opening the viewer" in err and "no window" not in err
    assert not (out / "turntable.gif").exists() and (out / "creature.fo").stat().st_size > 0
    assert not (out / "fitted.json").exists()  # --preset: nothing was fitted


def test_demo_without_an_x_server_writes_the_gif_and_says_why_first(tmp_path):
    dead = next(f":{n}" for n in range(9700, 9800) if not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    out = tmp_path / "demo"
    code, result, err = _demo_process(out, dead)
    assert code == 0, err
    assert result["window"] is False and (out / "turntable.gif").stat().st_size > 0 and (out / "still.png").stat().st_size > 0
    reason = f"cannot open a window on display '{dead}': no X server answers there"
    assert result["no_window_reason"] == reason
    lines = [line for line in err.splitlines() if line.startswith("furfit demo:")]
    # said before the slow work (the type sets; a fit would come first), then where it wrote
    assert lines[0] == f"furfit demo: no window ({reason}): will write a turntable GIF and a still PNG"
    assert lines[-1] == f"furfit demo: no window ({reason}): wrote {out / 'turntable.gif'} and {out / 'still.png'}"


def test_demo_without_display_variables_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "demo"
    assert main([*DEMO, "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert "DISPLAY and WAYLAND_DISPLAY are unset" in result["no_window_reason"]
    assert (out / "turntable.gif").stat().st_size > 0


def test_preset_and_photo_are_exclusive(tmp_path, capsys):
    assert main(["demo", "--preset", "rabbit", "--photo", str(tmp_path / "x.png")]) == 2
    assert "argument --photo: not allowed with argument --preset" in capsys.readouterr().err


def test_a_window_that_fails_after_the_check_still_gets_the_gif(tmp_path, capsys, monkeypatch):
    import furfit._display
    import furfit.render._viewer
    from furfit import NoGLContext

    def refuse(*args, **kwargs):
        raise NoGLContext("cannot open a window on display ':5': lost")

    monkeypatch.setattr(furfit._display, "window_problem", lambda: None)
    monkeypatch.setattr(furfit.render._viewer, "run_viewer", refuse)
    out = tmp_path / "demo"
    assert main([*DEMO, "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["window"] is False and result["no_window_reason"] == "cannot open a window on display ':5': lost"
    assert (out / "turntable.gif").stat().st_size > 0 and (out / "creature.fo").stat().st_size > 0
