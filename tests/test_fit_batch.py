"""``furfit batch`` and furfit.fit._batch (issue 20): the results table, resuming, bad
input, and one batch on a LocalCluster of two single-threaded worker processes with a
corrupt photo and a worker killed mid-photo, its table checked against single
``fit_photo`` calls with the same key.

The fits use the tiny generator and options of tests/test_fit_photo.py; the workers
compile once each, through a persistent compilation cache (a temporary folder unless
``JAX_COMPILATION_CACHE_DIR`` names one) that the restarted worker loads."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from furfit import _io
from furfit._cli import main
from furfit.fit import _batch

CORPUS = Path(__file__).parent / "fuzz_corpus"
#: The good photos of the cluster test (besides corrupt.png).
GOOD = ("dense", "fine", "sparse", "wavy")


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _shown(err: str) -> list[str]:
    """The lines a terminal shows of ``err`` (the progress bar rewrites its line with \\r)."""
    return [line.rsplit("\r", 1)[-1] for line in err.split("\n") if line.rsplit("\r", 1)[-1].strip()]


def _row(name, **values):
    return {"photo": f"/photos/{name}.png", "name": name, "hash": "ab" * 32, "status": _batch.FITTED, "error": None, **values}


# ----------------------------------------------------------------------------- the table


def test_table_has_every_parameter_with_its_sd_and_round_trips(tmp_path):
    rows = [_row("b", density=0.5, density_sd=0.01, curliness=0.2, curliness_sd=None, loss=1.5, result="successful", seconds=3.0, worker="tcp://w1"),
            {**_row("a"), "status": _batch.FAILED, "error": "a.png: not a readable image (cannot identify)"}]  # fmt: skip
    _batch.write_table(tmp_path, rows)
    with open(tmp_path / _batch.TABLE_CSV, newline="") as handle:
        table = list(csv.DictReader(handle))
    header = list(table[0])
    assert header[:3] == ["photo", "name", "hash"] and header[3:7] == ["density", "density_sd", "curliness", "curliness_sd"]
    assert header[-3:] == ["worker", "compiled", "error"]
    assert [row["name"] for row in table] == ["a", "b"]  # sorted by name
    assert table[1]["density"] == "0.5" and table[1]["curliness_sd"] == "" and "not a readable image" in table[0]["error"]
    back = _batch.read_table(tmp_path)
    assert back[1]["density_sd"] == 0.01 and back[1]["curliness_sd"] is None and back[0]["status"] == _batch.FAILED
    assert sorted(p.name for p in tmp_path.iterdir()) == [_batch.TABLE_CSV, _batch.TABLE_JSONL]  # no temporaries left


def test_a_damaged_table_is_refused_not_overwritten(tmp_path):
    (tmp_path / _batch.TABLE_JSONL).write_text('{"name": "a"}\n{"name": \n')
    with pytest.raises(_batch.CorruptFile, match="line 2"):
        _batch.read_table(tmp_path)


def test_completed_row_needs_every_file_the_same_hash_and_options(tmp_path):
    job = _batch.PhotoJob(path="/p/a.png", name="a", output=str(tmp_path), seed=3, options={"steps": 2})
    folder = tmp_path / "a"
    folder.mkdir()
    for name in _batch.RESULT_FILES:
        (folder / name).write_bytes(b"x")
    marker = {"hash": "h1", "fit": job.fingerprint(), "row": _row("a", density=0.4)}
    (folder / _batch.MARKER).write_text(json.dumps(marker))
    assert _batch.completed_row(folder, "h1", job.fingerprint())["density"] == 0.4
    assert _batch.completed_row(folder, "h2", job.fingerprint()) is None  # the photo changed
    other = _batch.PhotoJob(path="/p/a.png", name="a", output=str(tmp_path), seed=4, options={"steps": 2})
    assert _batch.completed_row(folder, "h1", other.fingerprint()) is None  # another seed
    (folder / "render.png").unlink()
    assert _batch.completed_row(folder, "h1", job.fingerprint()) is None  # incomplete


def test_leftovers_of_killed_workers_are_removed_and_nothing_else(tmp_path):
    for name in (".a.x1y2.part", ".a.q9.old", ".other.z.part", "a"):
        (tmp_path / name).mkdir()
    (tmp_path / ".results.csv.k3.part").write_text("")
    _batch._remove_leftovers(tmp_path, ["a"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.z.part", ".results.csv.k3.part", "a"]


def test_standard_deviations_read_the_fitters_sd_when_it_has_one():
    class Old:
        curl_regression = [{"sd": 0.05}]

    class New(Old):
        sd = {"density": 0.02, "thickness": float("nan")}

    assert _batch._standard_deviations(Old()) == {"curliness": 0.05}
    assert _batch._standard_deviations(New()) == {"density": 0.02, "thickness": None}


# ----------------------------------------------------------------------------- bad input


def test_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    (tmp_path / "empty").mkdir()
    code, _, err = _run(["batch", str(tmp_path / "empty"), "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "no images" in err and len(_shown(err)) == 1
    photo = tmp_path / "a.png"
    Image.fromarray(np.zeros((32, 32, 3), np.uint8)).save(photo)
    (tmp_path / "file").write_text("keep me")
    code, _, err = _run(["batch", str(photo), "-o", str(tmp_path / "file")], capsys)
    assert code == 2 and "a file of that name exists" in err and (tmp_path / "file").read_text() == "keep me"
    code, _, err = _run(["batch", str(photo), "--steps", "0", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "--steps" in err
    code, _, err = _run(["batch", str(photo), "--scheduler", "tcp://x:1", "--workers", "2", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "not allowed with" in err
    monkeypatch.setattr(_batch, "CONNECT_TIMEOUT", "1s")
    code, _, err = _run(["batch", str(photo), "--scheduler", "tcp://127.0.0.1:9", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in err and len(_shown(err)) == 1
    # Nothing ran: no photo folder and no table (the output folder itself may have been made).
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


# ----------------------------------------------------------------------------- on a cluster


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two single-threaded worker processes (with nannies, which restart a killed one),
    sharing a persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``, else a temporary
    folder)."""
    from distributed import Client, LocalCluster

    previous = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if previous in (None, ""):  # a cache the caller names is used as is (e.g. a warm one)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path_factory.mktemp("jax-cache"))  # the worker processes inherit it
    try:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=40) as local:
            with Client(local, set_as_default=False) as client:
                yield client
    finally:
        if previous is None:
            os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
        else:
            os.environ["JAX_COMPILATION_CACHE_DIR"] = previous


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """Four 32-pixel fur images (soft renders of three parameter sets, saved as PNG) and
    one file that is not an image."""
    from furfit.model import FurParams

    from test_fit_photo import soft_target

    folder = tmp_path_factory.mktemp("photos")
    for name, params, seed in (("dense", FurParams(0.7, 0.6, 0.3), 1), ("sparse", FurParams(0.4, 0.8, 0.7), 2), ("fine", FurParams(0.6, 0.3, 0.5), 3), ("wavy", FurParams(0.5, 0.5, 0.9), 4)):
        Image.fromarray(np.round(soft_target(params, seed=seed) * 255).astype(np.uint8)).save(folder / f"{name}.png")
    shutil.copy(CORPUS / "image-not-an-image.png", folder / "corrupt.png")
    return folder


def _executing(dask_worker):
    return [str(key) for key, state in dask_worker.state.tasks.items() if state.state == "executing"]


class _Killer:
    """Once the first photo is fitted (a worker has compiled), SIGKILL the first worker
    seen fitting a good photo in two polls ``every`` seconds apart (its nanny starts a
    new one)."""

    def __init__(self, client, every: float = 0.5):
        self.client, self.every = client, every
        self.pids = client.run(os.getpid)
        self.killed: dict | None = None
        self.thread: threading.Thread | None = None

    def __call__(self, row, counts):
        if self.thread is None and row["status"] == _batch.FITTED:
            self.thread = threading.Thread(target=self._kill, daemon=True)
            self.thread.start()

    def _kill(self):
        seen: set = set()
        for _ in range(2000):
            try:
                running = {(worker, key) for worker, keys in self.client.run(_executing).items() for key in keys if "corrupt" not in key}
            except Exception:  # a worker going away between the listing and the call
                running = set()
            for worker, key in running & seen:
                if worker in self.pids:
                    os.kill(self.pids[worker], signal.SIGKILL)
                    self.killed = {"worker": worker, "task": key}
                    return
            seen = running
            time.sleep(self.every)


@pytest.mark.slow  # each worker compiles the tiny fit (minutes on two shared cores), the restarted one again
def test_batch_on_two_workers_survives_a_corrupt_photo_and_a_killed_worker(cluster, photos, tmp_path):
    from test_fit_photo import TINY, TINY_SETTINGS

    out = tmp_path / "out"
    killer = _Killer(cluster)
    paths = sorted(photos.iterdir())
    summary = _batch.fit_batch(paths, out, scheduler=cluster, seed=5, settings=TINY_SETTINGS, progress=killer, **TINY)

    assert killer.killed is not None, "no worker was killed: the test did not test resubmission"
    assert (summary.fitted, summary.skipped, summary.failed) == (4, 0, 1)
    rows = {row["name"]: row for row in _batch.read_table(out)}
    assert set(rows) == {"corrupt", *GOOD}
    assert rows["corrupt"]["status"] == _batch.FAILED and "not an image" in rows["corrupt"]["error"]
    killed_name = next(name for name in rows if f"fit-{name}-" in killer.killed["task"])
    assert rows[killed_name]["status"] == _batch.FITTED and rows[killed_name]["worker"] != killer.killed["worker"]  # fitted again elsewhere
    # Nothing half-written: each photo's folder complete, no staging folder left.
    assert sorted(p.name for p in out.iterdir()) == sorted([*GOOD, _batch.TABLE_CSV, _batch.TABLE_JSONL])
    for name in GOOD:
        assert sorted(p.name for p in (out / name).iterdir()) == sorted((*_batch.RESULT_FILES, _batch.MARKER, _io.MARKER))  # the last: atomic_directory's output marker
    # Each worker compiled the fit once, not once per photo.
    compiles: dict = {}
    for row in rows.values():
        if row["status"] == _batch.FITTED:
            compiles[row["worker"]] = compiles.get(row["worker"], 0) + bool(row["compiled"])
    assert all(count <= 1 for count in compiles.values()), compiles

    # The table holds what single fit_photo calls with the same key give (run on a
    # worker, whose compilation they share, in its fitter thread, where its GL context is).
    def single_fit(path, seed, settings, options):
        def fit():
            import jax

            from furfit._images import load_image
            from furfit.fit import fit_photo

            result = fit_photo(load_image(path, min_size=16), key=jax.random.key(seed), settings=settings, **options)
            return {"values": {name: float(result.values[name]) for name in result.free}, "loss": result.loss, "result": result.result}

        return _batch._fitter_thread().submit(fit).result()

    with open(out / _batch.TABLE_CSV, newline="") as handle:
        table = {row["name"]: row for row in csv.DictReader(handle)}
    for name in GOOD:
        reference = cluster.submit(single_fit, str(photos / f"{name}.png"), 5, TINY_SETTINGS, TINY, pure=False).result()
        for parameter, value in reference["values"].items():
            assert float(table[name][parameter]) == pytest.approx(value, rel=1e-4, abs=1e-5), (name, parameter)
        assert float(table[name]["loss"]) == pytest.approx(reference["loss"], rel=1e-3)
        assert table[name]["result"] == reference["result"]
        assert table[name]["hash"] == _batch.photo_hash(photos / f"{name}.png")
        assert json.loads((out / name / "fitted.json").read_text())["density"] == pytest.approx(reference["values"]["density"], rel=1e-4, abs=1e-5)

    # Resumed: complete results with matching hashes are skipped, the bad photo retried.
    stamps = {name: (out / name / "fitted.json").stat().st_mtime_ns for name in GOOD}
    again = _batch.fit_batch(paths, out, scheduler=cluster, seed=5, settings=TINY_SETTINGS, **TINY)
    assert (again.fitted, again.skipped, again.failed) == (0, 4, 1)
    assert stamps == {name: (out / name / "fitted.json").stat().st_mtime_ns for name in stamps}
    assert {row["name"]: row["density"] for row in _batch.read_table(out) if row["name"] != "corrupt"} == {name: rows[name]["density"] for name in stamps}

    # A photo whose content changed is refitted, without --redo.
    changed = tmp_path / "changed"
    changed.mkdir()
    shutil.copy(photos / "dense.png", changed / "fine.png")  # same name as before, other content
    redone = _batch.fit_batch([photos / "dense.png", changed / "fine.png"], out, scheduler=cluster, seed=5, settings=TINY_SETTINGS, **TINY)
    assert (redone.fitted, redone.skipped) == (1, 1) and redone.rows["fine"]["status"] == _batch.FITTED
    assert redone.rows["fine"]["density"] == pytest.approx(rows["dense"]["density"], rel=1e-4, abs=1e-5)
    table = {row["name"]: row for row in _batch.read_table(out)}
    assert table["sparse"] == rows["sparse"] and table["fine"]["hash"] == rows["dense"]["hash"]  # untouched rows kept

    # redo refits a complete result; Ctrl-C leaves the table written so far complete.
    seen = []

    def interrupt(row, counts):
        seen.append(row)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _batch.fit_batch([photos / "sparse.png", photos / "dense.png"], out, scheduler=cluster, seed=5, settings=TINY_SETTINGS, redo=True, progress=interrupt, **TINY)
    assert seen[0]["status"] == _batch.FITTED
    table = {row["name"]: row for row in _batch.read_table(out)}
    assert set(table) == {"corrupt", *GOOD} and table[seen[0]["name"]]["hash"] == seen[0]["hash"]
    with open(out / _batch.TABLE_CSV, newline="") as handle:
        assert len(list(csv.DictReader(handle))) == 5


def test_cli_batch_of_one_bad_photo_is_one_line_exit_2_with_its_row(cluster, photos, tmp_path, capsys):
    """The command on a running scheduler: a lone photo that is not an image gives one
    line, exit code 2, and its error row in the table."""
    address = cluster.scheduler_info()["address"]
    code, _, err = _run(["batch", str(photos / "corrupt.png"), "--scheduler", address, "--json", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and len(_shown(err)) == 1 and "not an image" in err
    (row,) = _batch.read_table(tmp_path / "out")
    assert row["name"] == "corrupt" and row["status"] == _batch.FAILED
