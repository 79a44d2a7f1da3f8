"""camnoise.batch: results table, resumability, faults, groups, CLI (real LocalCluster)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from distributed.diagnostics.plugin import WorkerPlugin

import camnoise
from camnoise import batch
from camnoise.batch.engine import make_local_cluster
from camnoise.batch.inputs import expand_inputs
from camnoise.batch.jobs import BatchOptions
from camnoise.batch.table import partition_files, read_results
from camnoise.cli import main
from camnoise.errors import InvalidInputError
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.outputs.demo import make_scene
from camnoise.outputs.report import encode_png

CRF, SIGMA_S, SIGMA_C = 59, 0.10, 0.04
SHAPE = (192, 256)  # small images keep the suite fast; the benchmark uses 481 x 321
N_GOOD = 8


def _noisy(seed: int, shape: tuple[int, int] = SHAPE, sigma_s: float = SIGMA_S,
           sigma_c: float = SIGMA_C) -> np.ndarray:
    clean = make_scene(shape, rng=seed)
    return simulate_noise(clean, crf=CRF, sigma_s=sigma_s, sigma_c=sigma_c, rng=10_000 + seed)


def _png_with_exif(path: Path, image: np.ndarray, *, maker: str, model: str, iso: float,
                   exposure: float) -> None:
    from PIL import Image

    im = Image.fromarray(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8))
    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = maker, model
    sub = exif.get_ifd(0x8769)
    sub[0x8827], sub[0x829A] = int(iso), exposure
    im.save(path, exif=exif)


def _digest(paths: list[Path]) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


@pytest.fixture(scope="module")
def images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("batch_images")
    for i in range(N_GOOD):
        (d / f"shot{i:02d}.png").write_bytes(encode_png(_noisy(i)))
    (d / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    return d


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = make_local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def _keys(table) -> list[tuple[str, str]]:
    return list(zip(table.column("sha256").to_pylist(),
                    table.column("options_hash").to_pylist(), strict=True))


# --------------------------------------------------------------------------- inputs
def test_expand_inputs_files_folders_globs_lists(tmp_path: Path, images: Path) -> None:
    lst = tmp_path / "list.txt"
    lst.write_text(f"# shots\n{images / 'shot00.png'}\n\n{images / 'shot01.png'}\n")
    specs = expand_inputs([str(images / "shot02.png"), f"@{lst}", str(lst),
                           str(images / "shot0[34].png"), str(images),
                           str(tmp_path / "missing.png")])
    names = [Path(s.path).name for s in specs]
    # Order as given, folders sorted, no repeats; a missing named file is kept (its row errs).
    assert names[:5] == ["shot02.png", "shot00.png", "shot01.png", "shot03.png", "shot04.png"]
    assert sorted(names) == sorted({*(f"shot{i:02d}.png" for i in range(N_GOOD)),
                                    "corrupt.png", "missing.png"})
    assert all(os.path.isabs(s.path) for s in specs)
    missing = next(s for s in specs if s.path.endswith("missing.png"))
    assert missing.size is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidInputError, match="holds no image files"):
        expand_inputs([str(tmp_path / "empty")])
    with pytest.raises(InvalidInputError, match="matches no file"):
        expand_inputs([str(tmp_path / "*.nothing")])
    with pytest.raises(InvalidInputError, match="no inputs"):
        expand_inputs([])


def test_options_validation_and_hash() -> None:
    with pytest.raises(InvalidInputError, match=r"unknown job 'nope'.*estimate"):
        BatchOptions(job="nope")
    with pytest.raises(InvalidInputError, match="unknown estimate options \\['sigma'\\]"):
        BatchOptions(estimate={"sigma": 1})
    with pytest.raises(InvalidInputError, match="credibility"):
        BatchOptions(job="posterior", credibility=1.5)
    a, b = BatchOptions(seed=1), BatchOptions(seed=1, estimate={})
    assert a.options_hash() == b.options_hash()
    assert a.options_hash() != BatchOptions(seed=2).options_hash()
    assert a.options_hash() != BatchOptions(seed=1, estimate={"components": 6}).options_hash()
    # Posterior-only options do not change the key of an estimate batch.
    assert a.options_hash() == BatchOptions(seed=1, credibility=0.5).options_hash()


# --------------------------------------------------------------------------- cluster runs
def test_cluster_rows_match_in_process_estimates_and_truth(tmp_path: Path, images: Path,
                                                           client) -> None:
    inputs = sorted(images.glob("*.png"))
    before = _digest(inputs)
    out = tmp_path / "res"
    s = batch.run([images], out=out, client=client, options=BatchOptions(seed=3))
    assert (s.n_inputs, s.n_done, s.n_failed, s.n_skipped) == (N_GOOD + 1, N_GOOD, 1, 0)
    assert s.n_workers == 2
    assert s.engine.startswith("client")
    t = read_results(out)
    assert t.num_rows == N_GOOD + 1
    assert len(set(_keys(t))) == t.num_rows
    rows = {Path(r["path"]).name: r for r in t.to_pylist()}
    bad = rows["corrupt.png"]
    assert bad["status"] == "error"
    assert "corrupt.png" in bad["error"]
    assert bad["error_type"] == "ReadError"
    assert bad["sigma"] is None
    truth = true_nlf(CRF, SIGMA_S, SIGMA_C)
    g = truth.channels.index("G")
    for i in (0, 5):
        r = rows[f"shot{i:02d}.png"]
        p = images / f"shot{i:02d}.png"
        assert r["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
        assert r["size"] == p.stat().st_size
        assert (r["height"], r["width"]) == SHAPE
        assert r["maker"] is None
        assert r["iso"] is None
        ref = camnoise.estimate_nlf(camnoise.read_image(p, raw_mode="rgb").array, rng=3)
        np.testing.assert_array_equal(np.array(r["sigma"]), ref.sigma)  # same seed, same bits
        np.testing.assert_array_equal(np.array(r["valid"]), ref.valid)
        assert r["valid_fraction"] == pytest.approx(ref.valid.mean())
        # The flat columns are the curve at fixed intensities; σ is near the truth there.
        assert r["sigma_G_050"] == pytest.approx(ref(0.5, "G"))
        assert r["sigma_G_050"] == pytest.approx(truth(0.5, g), rel=0.25)
    assert _digest(inputs) == before  # inputs never modified
    # Only whole partitions and the run summary are in the folder.
    assert {p.name for p in out.iterdir()} == {*(q.name for q in partition_files(out)),
                                              "_runs"}


def test_rerun_skips_finished_rows_and_identical_content(tmp_path: Path, images: Path,
                                                         client) -> None:
    out = tmp_path / "res"
    first = batch.run([images], out=out, client=client)
    again = batch.run([images], out=out, client=client)
    assert (again.n_skipped, again.n_done, again.n_failed, again.partitions) == (
        N_GOOD + 1, 0, 0, 0)
    # A copy under another name is recognised by its content hash inside the worker,
    # not computed again, and not written twice.
    extra = tmp_path / "more"
    extra.mkdir()
    (extra / "copy.png").write_bytes((images / "shot01.png").read_bytes())
    (extra / "copy2.png").write_bytes((images / "shot01.png").read_bytes())
    third = batch.run([images, extra], out=out, client=client)
    assert third.n_skipped == N_GOOD + 3
    assert third.n_done == 0
    t = read_results(out, dedupe=False)
    assert t.num_rows == first.n_done + first.n_failed
    assert len(set(_keys(t))) == t.num_rows


def test_identical_new_files_in_one_run_are_written_once(tmp_path: Path, images: Path,
                                                         client) -> None:
    d = tmp_path / "dups"
    d.mkdir()
    for name in ("a.png", "b.png"):
        (d / name).write_bytes((images / "shot02.png").read_bytes())
    s = batch.run([d], out=tmp_path / "res", client=client)
    assert (s.n_done, s.n_duplicates) == (1, 1)
    assert read_results(tmp_path / "res", dedupe=False).num_rows == 1


def test_grouped_tasks_give_the_rows_of_single_tasks(tmp_path: Path, images: Path,
                                                     client) -> None:
    one = batch.run([images], out=tmp_path / "one", client=client, group=1)
    three = batch.run([images], out=tmp_path / "three", client=client, group=3)
    assert (three.n_done, three.n_failed) == (one.n_done, one.n_failed) == (N_GOOD, 1)
    a = {r["sha256"]: r for r in read_results(tmp_path / "one").to_pylist()}
    b = {r["sha256"]: r for r in read_results(tmp_path / "three").to_pylist()}
    assert a.keys() == b.keys()
    for k in a:
        assert (a[k]["status"], a[k]["sigma"], a[k]["valid"]) == (
            b[k]["status"], b[k]["sigma"], b[k]["valid"])


def test_group_size_waits_for_a_measure_then_fills_half_a_second() -> None:
    from camnoise.batch.engine import MAX_GROUP, group_size

    assert group_size([0.1], remaining=500, n_threads=2) == 1  # one worker not heard from
    assert group_size([0.1, 0.1], remaining=500, n_threads=2) == 5
    assert group_size([0.001] * 4, remaining=10_000, n_threads=2) == MAX_GROUP
    assert group_size([5.0, 5.0], remaining=500, n_threads=2) == 1  # long inputs alone
    # The tail: never more than a quarter of what is left per worker thread.
    assert group_size([0.1, 0.1], remaining=16, n_threads=2) == 2
    assert group_size([0.1, 0.1], remaining=500, n_threads=2, fixed=7) == 7
    # 100 worker threads: tasks of 2 s keep the driver at half its capacity.
    assert group_size([0.6] * 100, remaining=10**6, n_threads=100) == 4


@pytest.mark.parametrize("group", [None, 4])
def test_killed_worker_table_complete_without_duplicates(tmp_path: Path, client,
                                                         group: int | None) -> None:
    d = tmp_path / "imgs"
    d.mkdir()
    n = 8
    for i in range(n):
        (d / f"k{i:02d}.png").write_bytes(encode_png(_noisy(100 + i)))
    killed: list[int] = []
    client.wait_for_workers(2, timeout=120)  # the nanny restarts a worker killed before

    def kill_one(row: dict) -> None:
        # After the first row, SIGKILL the worker that did *not* just finish (it holds
        # tasks in flight); Dask reschedules them and the nanny starts a new process.
        if not killed and row["status"] == "ok":
            pids = client.run(os.getpid)
            done_pid = int(row["worker"].rsplit(":", 1)[1])
            victim = next(p for p in pids.values() if p != done_pid)
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    s = batch.run([d], out=tmp_path / "res", client=client, on_row=kill_one, window=6,
                  group=group)
    assert killed
    t = read_results(tmp_path / "res", dedupe=False)
    assert (s.n_done, s.n_failed) == (n, 0)
    assert t.num_rows == n
    assert len(set(_keys(t))) == n
    assert set(t.column("status").to_pylist()) == {"ok"}


def test_retry_errors_keeps_one_row_per_key(tmp_path: Path, images: Path) -> None:
    d = tmp_path / "in"
    d.mkdir()
    (d / "good.png").write_bytes((images / "shot03.png").read_bytes())
    (d / "bad.png").write_bytes(b"broken")
    out = tmp_path / "res"
    batch.run([d], out=out, scheduler="synchronous")
    s = batch.run([d], out=out, scheduler="synchronous", retry_errors=True)
    assert (s.n_skipped, s.n_failed) == (1, 1)  # the error is tried again; the ok row is not
    t = read_results(out)
    assert t.num_rows == 2
    assert len(set(_keys(t))) == 2
    bad = [r for r in t.to_pylist() if r["path"].endswith("bad.png")]
    assert len(bad) == 1
    assert bad[0]["run_id"] == s.run_id


# A process started in the background by a non-interactive shell (CI runners, nohup
# jobs) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler;
# the command under test gets Python's default handler back, as in a terminal.
_CLI_WITH_SIGINT = ("import runpy, signal; "
                    "signal.signal(signal.SIGINT, signal.default_int_handler); "
                    "runpy.run_module('camnoise', run_name='__main__', alter_sys=True)")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_then_rerun_completes_without_recomputation(tmp_path: Path, sig,
                                                               client) -> None:
    d = tmp_path / "imgs"
    d.mkdir()
    # The posterior job (about a second an input) leaves seconds between the second
    # partition and the end of the run, so the signal lands mid-run even when this
    # test process is starved of CPU by a loaded machine.
    n = 12
    for i in range(n):
        (d / f"s{i:02d}.png").write_bytes(encode_png(_noisy(200 + i)))
    client.wait_for_workers(2, timeout=120)
    out = tmp_path / "res"
    # The command drives the test's cluster through --scheduler (the driver is the
    # process that gets the signal).
    cmd = [sys.executable, "-c", _CLI_WITH_SIGINT, "batch", str(d), "--out", str(out),
           "--scheduler", client.scheduler.address, "--partition-rows", "1", "--job",
           "posterior", "--max-steps", "2000", "-q"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            text=True)
    deadline = time.monotonic() + 120
    while len(partition_files(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout
    assert "run the same command again" in stderr
    first = read_results(out, dedupe=False)
    k = first.num_rows
    assert 2 <= k < n
    assert len(set(_keys(first))) == k
    first_rows = {r["sha256"]: r["finished_at"] for r in first.to_pylist()}
    rerun = subprocess.run([*cmd[:-1], "--json"], capture_output=True, text=True, env=env,
                           timeout=300, check=False)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads(rerun.stdout)
    assert summary["n_skipped"] == k
    assert summary["n_done"] == n - k
    t = read_results(out, dedupe=False)
    assert t.num_rows == n
    assert len(set(_keys(t))) == n
    # The rows of the interrupted run are untouched: nothing finished was computed again.
    again = {r["sha256"]: r["finished_at"] for r in t.to_pylist() if r["sha256"] in first_rows}
    assert again == first_rows


# --------------------------------------------------------------------------- other jobs
def test_posterior_job_band_contains_median(tmp_path: Path, images: Path) -> None:
    opts = BatchOptions(job="posterior", seed=1, max_steps=400)
    s = batch.run([images / "shot04.png"], out=tmp_path / "res", options=opts,
                  scheduler="synchronous")
    assert s.n_done == 1
    r = read_results(tmp_path / "res").to_pylist()[0]
    med, lo, hi = (np.array(r[k]) for k in ("sigma", "lower", "upper"))
    valid = np.array(r["valid"])
    assert np.all(lo[valid] <= med[valid])
    assert np.all(med[valid] <= hi[valid])
    assert r["uncertainty"] > 0
    assert "posterior" in r["uncertainty_source"]


def test_stack_job_on_a_session_folder(tmp_path: Path) -> None:
    clean = tmp_path / "clean.png"
    clean.write_bytes(encode_png(make_scene(SHAPE, rng=7)))
    sess = tmp_path / "sessions" / "cam"
    assert main(["simulate", str(clean), "--crf", str(CRF), "--sigma-s", "0.1", "--sigma-c",
                 "0.04", "--frames", "4", "--out", str(sess), "-q"],
                stdout=io.StringIO()) == 0
    before = _digest(sorted(sess.iterdir()))
    s = batch.run([tmp_path / "sessions"], out=tmp_path / "res",
                  options=BatchOptions(job="stack"), scheduler="synchronous")
    assert (s.n_inputs, s.n_done) == (1, 1)
    r = read_results(tmp_path / "res").to_pylist()[0]
    assert r["kind"] == "session"
    assert r["n_samples"] == 4
    assert r["method"] == "stack"
    truth = true_nlf(CRF, 0.1, 0.04)
    g = list(r["channels"]).index("G")
    sig, valid = np.array(r["sigma"])[g], np.array(r["valid"])[g]
    rel = np.abs(sig[valid] - truth.sigma[g][valid]) / truth.sigma[g][valid]
    assert valid.sum() > 20
    assert np.median(rel) < 0.1
    assert _digest(sorted(sess.iterdir())) == before  # the session folder is not modified


# --------------------------------------------------------------------------- groups
@pytest.fixture(scope="module")
def grouped(tmp_path_factory: pytest.TempPathFactory, client) -> Path:
    d = tmp_path_factory.mktemp("grouped")
    for i in range(6):
        _png_with_exif(d / f"a{i}.png", _noisy(300 + i), maker="Acme", model="X1", iso=100,
                       exposure=0.01)
    # Same camera tag, but twice the noise: the shot that does not belong.
    _png_with_exif(d / "a_odd.png", _noisy(399, sigma_s=0.2, sigma_c=0.08), maker="Acme",
                   model="X1", iso=100, exposure=0.01)
    for i in range(2):
        _png_with_exif(d / f"b{i}.png", _noisy(400 + i, sigma_c=0.06), maker="Acme",
                       model="X1", iso=800, exposure=0.002)
    out = d / "res"
    batch.run([d], out=out, client=client)
    return out


def test_metadata_columns_from_exif(grouped: Path) -> None:
    rows = {Path(r["path"]).name: r for r in read_results(grouped).to_pylist()}
    r = rows["b1.png"]
    assert (r["maker"], r["model"], r["iso"], r["exposure"]) == ("Acme", "X1", 800.0, 0.002)


def test_png_metadata_reads_the_header_not_the_pixels(tmp_path: Path, monkeypatch) -> None:
    from PIL import ImageFile

    from camnoise.batch.jobs import read_metadata

    plain, tagged = tmp_path / "plain.png", tmp_path / "tagged.png"
    plain.write_bytes(encode_png(_noisy(7)))
    _png_with_exif(tagged, _noisy(8), maker="Acme", model="X1", iso=400, exposure=0.01)
    loads: list[str] = []
    real_load = ImageFile.ImageFile.load

    def counting_load(self):
        loads.append(str(getattr(self, "filename", "")))
        return real_load(self)

    monkeypatch.setattr(ImageFile.ImageFile, "load", counting_load)
    assert read_metadata(plain) == {"maker": None, "model": None, "iso": None,
                                    "exposure": None}
    assert read_metadata(tagged) == {"maker": "Acme", "model": "X1", "iso": 400.0,
                                     "exposure": 0.01}
    assert loads == []  # no pixel decoded just to look for EXIF


def test_repeatability_by_group_flags_the_odd_shot(grouped: Path) -> None:
    groups = batch.repeatability_by_group(grouped, group_by="maker,model,iso")
    by_iso = {dict(g.key)["iso"]: g for g in groups}
    a = by_iso[100.0]
    assert a.n_shots == 7
    assert a.verdict == "inconsistent"
    assert [Path(p).name for p in a.outliers] == ["a_odd.png"]
    assert "left out" in a.threshold_source
    assert np.all(np.isfinite(a.thresholds))
    odd = [Path(p).name for p in a.paths].index("a_odd.png")
    assert a.median_distance[odd] > 3 * a.thresholds[odd]
    # Two shots and no split-half distances: no honest threshold, said so.
    b = by_iso[800.0]
    assert b.verdict == "insufficient"
    assert "--split-half" in b.reason
    with pytest.raises(InvalidInputError, match="cannot group by \\['lens'\\]"):
        batch.repeatability_by_group(grouped, group_by="maker,lens")


def test_cli_repeatability_from_and_report(grouped: Path, tmp_path: Path, capsys) -> None:
    assert main(["repeatability", "--from", str(grouped), "--group-by", "iso"]) == 0
    text = capsys.readouterr().out
    assert "[iso=100] 7 shots: inconsistent" in text
    assert "OUTLIER" in text
    assert "threshold" in text
    assert "[iso=800] 2 shots: insufficient" in text
    assert main(["repeatability", "--from", str(grouped), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["groups"]) == 2
    assert main(["repeatability", "a.png", "--from", str(grouped)]) == 2
    index = tmp_path / "rep" / "index.html"
    assert main(["report", str(grouped), "-o", str(index)]) == 0
    pages = sorted(index.parent.glob("group-*.html"))
    assert len(pages) == 2
    assert "a_odd.png" in pages[0].read_text()
    assert "data:image/png;base64" in pages[0].read_text()


# --------------------------------------------------------------------------- CLI
def test_cli_batch_synchronous_json_and_usage(tmp_path: Path, images: Path, capsys) -> None:
    out = tmp_path / "res"
    rc = main(["batch", str(images / "shot00.png"), str(images / "corrupt.png"), "--out",
               str(out), "--scheduler", "synchronous", "--json"])
    assert rc == 1  # one input failed; its row holds the error
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert (doc["n_done"], doc["n_failed"], doc["engine"]) == (1, 1, "synchronous")
    # the failed input is named with its error, and where every row is
    failed = [line for line in cap.err.splitlines() if line.startswith("camnoise: failed: ")]
    assert len(failed) == 1
    assert "corrupt.png" in failed[0]
    assert "shot00.png" not in cap.err
    assert f"1 input(s) failed; every row is in {out}" in cap.err
    assert main(["batch", str(images), "--out", str(out), "--workers", "2", "--scheduler",
                 "tcp://127.0.0.1:1"]) == 2
    assert main(["batch", str(images)]) == 2  # --out is required
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["batch", str(images), "--out", str(f), "--scheduler", "synchronous"]) == 1
    assert "not a directory" in capsys.readouterr().err


def test_import_camnoise_does_not_import_dask() -> None:
    code = ("import sys, camnoise, camnoise.cli, camnoise.batch; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', "
            "'pyarrow')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=False)
    assert r.returncode == 0, r.stdout + r.stderr


class _ExitOnBoom(WorkerPlugin):
    """Worker plugin: the worker process dies on any input named ``boom*``."""

    name = "camnoise-test-exit-on-boom"

    def setup(self, worker) -> None:
        import camnoise.batch.jobs as jobs

        real = jobs.run_task

        def run_task(spec, options, known=None):
            if Path(spec.path).name.startswith("boom"):
                os._exit(3)
            return real(spec, options, known)

        jobs.run_task = run_task


def test_an_input_that_kills_its_worker_fails_alone_not_its_group(tmp_path: Path) -> None:
    import cloudpickle
    import dask
    from distributed import Client

    d = tmp_path / "imgs"
    d.mkdir()
    names = ["a0.png", "a1.png", "boom.png", "a2.png", "a3.png"]
    for i, name in enumerate(names):
        (d / name).write_bytes(encode_png(_noisy(300 + i, shape=(96, 128))))
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
            cluster = make_local_cluster(1)
        with cluster, Client(cluster) as c:
            c.register_plugin(_ExitOnBoom())
            # One task in flight: an innocent input is never on the worker when it dies
            # (Dask blames every task the dead worker held).
            s = batch.run([d], out=tmp_path / "res", client=c, group=len(names), window=1)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    rows = {Path(r["path"]).name: r for r in read_results(tmp_path / "res").to_pylist()}
    assert set(rows) == set(names)
    assert rows["boom.png"]["status"] == "error"
    assert rows["boom.png"]["error_type"] == "KilledWorker"
    assert {rows[n]["status"] for n in names if n != "boom.png"} == {"ok"}
    assert (s.n_done, s.n_failed, s.n_duplicates) == (4, 1, 0)


def test_an_interrupt_while_the_cluster_starts_says_so(tmp_path: Path, images: Path,
                                                        monkeypatch) -> None:
    # Ctrl-C before the cluster is up: the summary says no engine ran, not "synchronous,
    # 1 worker", and nothing was computed.
    import contextlib

    from camnoise.batch import engine

    @contextlib.contextmanager
    def starting(*_a, **_k):
        raise KeyboardInterrupt
        yield  # pragma: no cover

    monkeypatch.setattr(engine, "_engine", starting)
    with pytest.raises(batch.BatchInterrupted) as info:
        batch.run([str(images / "shot00.png")], out=tmp_path / "res")
    s = info.value.summary
    assert (s.engine, s.n_workers, s.n_done) == (engine.NOT_STARTED, 0, 0)
    assert "not started" in s.text()
    assert "synchronous" not in s.text()


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_prints_one_line(tmp_path: Path) -> None:
    # Ctrl-C reaches the terminal's whole foreground group, the local cluster's workers
    # too: the command says what was saved in one line, no worker prints a traceback.
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(36):  # enough that the run is still going when the signal arrives
        (d / f"s{i:02d}.png").write_bytes(encode_png(_noisy(300 + i)))
    cmd = [sys.executable, "-m", "camnoise", "batch", str(d), "--out", str(tmp_path / "res"),
           "--job", "posterior", "--workers", "2", "--partition-rows", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"), start_new_session=True)
    deadline = time.monotonic() + 120
    while (len(partition_files(tmp_path / "res")) < 1 and proc.poll() is None
           and time.monotonic() < deadline):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) <= 5, err
    assert "run the same command again" in err
