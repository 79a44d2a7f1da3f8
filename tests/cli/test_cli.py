import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from camnoise import cli
from camnoise._version import __version__
from camnoise.nlf import NLF, StackNLF
from camnoise.outputs import report
from camnoise.outputs.demo import make_scene

REPO = Path(__file__).resolve().parents[2]
COMMANDS = ["estimate", "posterior", "stack", "compare", "repeatability", "simulate", "demo",
            "denoise", "edges", "report"]


def run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def scene_png(tmp_path_factory):
    """A generated piecewise-smooth clean scene (the 'generated example')."""
    d = tmp_path_factory.mktemp("scene")
    p = d / "scene.png"
    p.write_bytes(report.encode_png(make_scene((160, 224), rng=3)))
    return p


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, scene_png):
    """`camnoise simulate` output: 6 noisy frames and the true NLF."""
    out = tmp_path_factory.mktemp("sim")
    code = cli.main(["simulate", str(scene_png), "--crf", "50", "--sigma-s", "0.03",
                     "--sigma-c", "0.006", "--frames", "6", "--out", str(out), "--seed", "4",
                     "--quiet"])
    assert code == 0
    return out


# --------------------------------------------------------------------------- conventions
def test_help_lists_every_command(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for c in COMMANDS:
        assert c in out
    assert "camnoise demo" in out


@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_has_help_and_json(capsys, command):
    code, out, _ = run(capsys, command, "--help")
    assert code == 0
    assert f"camnoise {command}" in out
    assert "--json" in out


def test_version(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0
    assert out.strip() == f"camnoise {__version__}"


@pytest.mark.parametrize("argv", [[], ["nosuchcommand"], ["estimate"],
                                  ["simulate", "x.png", "--crf", "1", "--sigma-s", "-1",
                                   "--sigma-c", "0"],
                                  ["stack", "a.png", "b.png", "--darktable"]])
def test_usage_errors_exit_2(capsys, argv):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert "usage:" in err
    assert out == ""


def test_missing_file_is_one_line_error_naming_it(capsys, tmp_path):
    missing = tmp_path / "nothere.png"
    code, out, err = run(capsys, "simulate", str(missing), "--crf", "1", "--sigma-s", "0.1",
                         "--sigma-c", "0.01", "--out", str(tmp_path))
    assert code == 1
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("camnoise: error: ")
    assert "nothere.png" in lines[0]
    assert "Traceback" not in err


def test_corrupt_file_names_file_and_debug_shows_traceback(capsys, tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png at all")
    argv = ["edges", str(bad), "--out", str(tmp_path)]
    code, _, err = run(capsys, *argv)
    assert code == 1
    assert "broken.png" in err
    assert "Traceback" not in err
    code, _, err = run(capsys, *argv, "--debug")
    assert code == 1
    assert "Traceback" in err


def test_subprocess_module_and_installed_script(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "camnoise", "--help"], capture_output=True,
                       text=True, env=env, timeout=60, check=False)
    assert r.returncode == 0
    assert "repeatability" in r.stdout
    script = Path(sys.executable).with_name("camnoise")
    if script.exists() or shutil.which("camnoise"):
        exe = str(script) if script.exists() else shutil.which("camnoise")
        r = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60,
                           check=False)
        assert r.returncode == 0
        assert __version__ in r.stdout


def test_broken_pipe_is_quiet(tmp_path, simulated):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = (f"{sys.executable} -m camnoise report {simulated / 'scene.true_nlf.json'} "
           f"--out {tmp_path} --rows 200 | head -n 1")
    r = subprocess.run(cmd, shell=True, capture_output=True, text=True, env=env, timeout=120,
                       check=False)
    assert r.stdout.startswith("scene.true_nlf.json")
    assert "Traceback" not in r.stderr
    assert "BrokenPipe" not in r.stderr


# --------------------------------------------------------------------------- simulate / stack
def test_simulate_writes_frames_and_the_true_nlf(simulated, capsys, scene_png):
    from camnoise.io.readers import read_image
    from camnoise.model import simulate

    frames = sorted(simulated.glob("scene.noisy.*.png"))
    assert len(frames) == 6
    a = read_image(frames[0]).array
    b = read_image(frames[1]).array
    clean = read_image(scene_png).array
    assert a.shape == clean.shape
    assert not np.array_equal(a, b)  # independent noise per frame
    assert 0.005 < np.std(a - clean) < 0.1
    doc = json.loads((simulated / "scene.true_nlf.json").read_text())
    assert doc["params"]["sigma_s"] == 0.03
    assert doc["inputs"][0]["sha256"] == report.file_sha256(scene_png)
    truth = NLF.from_dict(doc["result"])
    np.testing.assert_allclose(truth.sigma, simulate.true_nlf(50, 0.03, 0.006).sigma)
    # --json prints the same kind of document
    code, out, _ = run(capsys, "simulate", str(scene_png), "--crf", "50", "--sigma-s", "0.03",
                       "--sigma-c", "0.006", "--out", str(simulated / "again"), "--json", "-q")
    assert code == 0
    assert json.loads(out)["kind"] == "simulate"


def test_written_json_puts_each_list_of_numbers_on_one_line(simulated):
    from camnoise.cli._context import _json_text

    text = (simulated / "scene.true_nlf.json").read_text()
    doc = json.loads(text)
    assert text == _json_text(doc)
    assert len(text) < 0.75 * len(json.dumps(doc, indent=2))
    assert len(text.splitlines()) < 300  # 3 x 256 σ and valid flags, a line per channel
    odd = {"a": [1.5, -2e-07, True, None], "s": "[1,  2]", "n": [[1, 2], [3, 4]], "e": []}
    got = _json_text(odd)
    assert json.loads(got) == odd  # strings untouched (no newline is inside one)
    assert '"a": [1.5, -2e-07, true, null]' in got
    assert '"s": "[1,  2]"' in got


def test_stack_from_frames_matches_the_truth(simulated, capsys, tmp_path):
    frames = sorted(str(p) for p in simulated.glob("scene.noisy.*.png"))
    code, out, err = run(capsys, "stack", *frames, "--out", str(tmp_path))
    assert code == 0, err
    assert "stack NLF" in out
    assert "measured over 6 frames" in out
    doc = json.loads(next(tmp_path.glob("*.stack.json")).read_text())
    st = StackNLF.from_dict(doc["result"])
    truth = NLF.from_dict(json.loads((simulated / "scene.true_nlf.json").read_text())["result"])
    ok = st.valid & np.isfinite(st.sigma) & (st.count >= 200)
    ok[:, :20] = False
    ok[:, -20:] = False
    assert ok.sum() > 100
    rel = np.abs(st.sigma[ok] - truth.sigma[ok]) / truth.sigma[ok]
    assert np.median(rel) < 0.1
    assert len(doc["inputs"]) == 6
    assert (tmp_path / f"{Path(frames[0]).stem}.report.html").exists()
    # the same from a directory of frames
    d = tmp_path / "frames"
    d.mkdir()
    for f in frames:
        shutil.copy(f, d)
    code, out, err = run(capsys, "stack", str(d), "--no-write", "--json")
    assert code == 0, err
    st2 = StackNLF.from_dict(json.loads(out)["result"])
    np.testing.assert_allclose(st2.sigma[ok], st.sigma[ok])


@pytest.mark.slow
def test_stack_dng_and_profile_write_one_profile(capsys, tmp_path, shared_data):
    # One fit and one code path for `stack --dng/--darktable` and `profile`,
    # the offset fitted at black (the dark offset), not at raw code 0.
    session = REPO / "calib_sessions" / "emva1288_ccd"
    if not (session / "session.toml").exists():
        pytest.skip("calib_sessions/emva1288_ccd not in this checkout")
    code, out, err = run(capsys, "stack", str(session), "--out", str(tmp_path / "s"), "--dng",
                         "--darktable", "--maker", "Basler", "--model", "CCD", "--iso", "100")
    assert code == 0, err
    assert "DNG NoiseProfile" in out
    assert "EMVA 1288 summary" in out
    code, _, err = run(capsys, "profile", str(session), "--out", str(tmp_path / "p"),
                       "--maker", "Basler", "--model", "CCD")
    assert code == 0, err

    def darktable(path):
        (maker,) = json.loads(path.read_text())["noiseprofiles"]
        (entry,) = maker["models"][0]["profiles"]
        assert entry["iso"] == 100
        return entry["a"][0], entry["b"][0]

    S, O = darktable(tmp_path / "s" / "noiseprofiles.json")
    S_p, O_p = darktable(tmp_path / "p" / "noiseprofiles.json")
    assert S == pytest.approx(S_p, rel=1e-9)
    assert O == pytest.approx(O_p, rel=1e-9)
    # σ at black, in DN of the 4095 − 14.78 DN above the dark offset, is the measured dark noise
    emva = json.loads((tmp_path / "s" / "emva1288_ccd.stack.json").read_text())["emva"]
    black = float(np.mean(emva["dark_mean"]))
    assert np.sqrt(O) * (4095 - black) == pytest.approx(emva["sigma_y_dark"], rel=0.02)
    assert S * (4095 - black) == pytest.approx(emva["K"], rel=0.02)
    for dng in (tmp_path / "s" / "emva1288_ccd.dng_noiseprofile.json",
                tmp_path / "p" / "dng_noiseprofile.json"):
        (entry,) = json.loads(dng.read_text())["profiles"]
        assert entry["values"] == [S, O]
    assert not (session / "results" / ".nlf.json.tmp").exists()


def test_profile_fit_failure_is_exit_1(capsys, tmp_path):
    flat = np.full((32, 32), 1000, np.uint16)
    frames = []
    for k in range(3):
        p = tmp_path / f"flat{k}.png"
        noisy = flat + np.random.default_rng(k).integers(0, 20, flat.shape).astype(np.uint16)
        p.write_bytes(report.encode_png(noisy / 65535.0, bits=16))
        frames.append(str(p))
    code, _out, err = run(capsys, "stack", *frames, "--out", str(tmp_path / "o"), "--dng")
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("camnoise: warning: ")
    assert "not declared raw" in lines[0]
    assert lines[1].startswith("camnoise: error: ")
    assert "photon-transfer points" in lines[1]


# --------------------------------------------------------------------------- apply / report
def test_denoise_and_edges_with_a_given_nlf(simulated, capsys, tmp_path):
    from camnoise.io.readers import read_image

    noisy = simulated / "scene.noisy.000.png"
    nlf = simulated / "scene.true_nlf.json"
    out = tmp_path / "den.png"
    code, txt, err = run(capsys, "denoise", str(noisy), "--nlf", str(nlf), "-o", str(out),
                         "--range-noise", "input")
    assert code == 0, err
    assert f"output: {out}" in txt
    a = read_image(noisy).array
    d = read_image(out).array
    assert d.shape == a.shape
    assert np.std(np.diff(d, axis=1)) < np.std(np.diff(a, axis=1))  # smoother
    out2 = tmp_path / "den_residual.png"
    code, txt, err = run(capsys, "denoise", str(noisy), "--nlf", str(nlf), "-o", str(out2),
                         "--json")  # the default: the library's residual range σ
    assert code == 0, err
    assert json.loads(txt)["result"]["range_noise"] == "residual"
    r = read_image(out2).array
    assert np.std(np.diff(r, axis=1)) < np.std(np.diff(a, axis=1))
    assert not np.array_equal(r, d)  # the option reaches the filter
    code, txt, err = run(capsys, "edges", str(noisy), "--nlf", str(nlf), "--out", str(tmp_path),
                         "--json")
    assert code == 0, err
    res = json.loads(txt)["result"]
    assert 0 < res["edge_fraction"] < 0.3
    e = read_image(tmp_path / "scene.noisy.000.edges.png").array
    assert e.max() == 1.0


def test_never_overwrites_an_input(simulated, capsys, tmp_path):
    src = tmp_path / "in.png"
    shutil.copy(simulated / "scene.noisy.000.png", src)
    before = src.read_bytes()
    code, _, err = run(capsys, "denoise", str(src), "--nlf",
                       str(simulated / "scene.true_nlf.json"), "-o", str(src))
    assert code == 1
    assert "refusing to overwrite the input" in err
    assert src.read_bytes() == before


def test_batch_estimate_goes_on_after_a_bad_image(simulated, tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"junk")
    good = simulated / "scene.noisy.001.png"
    code, out, err = run(capsys, "estimate", str(bad), str(good), "--no-write",
                         "--components", "5", "-q")
    assert code == 1
    assert "bad.png" in err
    assert err.count("camnoise: error:") == 1
    assert "scene.noisy.001.png: noise level function" in out


def test_estimate_accepts_a_directory_and_rejects_an_empty_one(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, "estimate", str(empty), "--no-write")
    assert code == 1
    assert "holds no image files" in err
    assert str(empty) in err


def test_report_command_builds_html(simulated, capsys, tmp_path):
    out = tmp_path / "r.html"
    code, txt, err = run(capsys, "report", str(simulated / "scene.true_nlf.json"), "-o",
                         str(out), "--title", "My cameras")
    assert code == 0, err
    html = out.read_text()
    assert "<title>My cameras</title>" in html
    assert html.count("data:image/png;base64,") == 1
    assert "σ R (DN)" in txt


# --------------------------------------------------------------------------- estimator-based
@pytest.mark.slow
def test_estimate_table_json_and_files(simulated, capsys, tmp_path):
    noisy = simulated / "scene.noisy.000.png"
    code, out, err = run(capsys, "estimate", str(noisy), "--out", str(tmp_path), "--seed", "1",
                         "--components", "5")
    assert code == 0, err
    assert "scene.noisy.000.png: noise level function" in out
    assert "*: extrapolated (no data support)" in out
    for name in ("scene.noisy.000.nlf.json", "scene.noisy.000.nlf.png",
                 "scene.noisy.000.report.html"):
        assert (tmp_path / name).exists()
    doc = json.loads((tmp_path / "scene.noisy.000.nlf.json").read_text())
    assert doc["inputs"][0]["sha256"] == report.file_sha256(noisy)
    est = NLF.from_dict(doc["result"])
    truth = NLF.from_dict(json.loads((simulated / "scene.true_nlf.json").read_text())["result"])
    v = est.valid
    assert v.sum() > 100
    assert np.median(np.abs(est.sigma[v] - truth.sigma[v]) / truth.sigma[v]) < 0.3
    code, out2, _ = run(capsys, "estimate", str(noisy), "--no-write", "--json", "--seed", "1",
                        "--components", "5")
    assert code == 0
    again = NLF.from_dict(json.loads(out2)["result"])
    np.testing.assert_array_equal(again.sigma, est.sigma)  # same seed, same result


@pytest.mark.slow
def test_estimate_json_leaves_the_samples_to_a_side_file_on_request(simulated, capsys, tmp_path):
    from camnoise import estimate_nlf, read_image
    from camnoise.single.options import EstimateOptions

    noisy = simulated / "scene.noisy.000.png"
    argv = ["estimate", str(noisy), "--out", str(tmp_path), "--components", "5"]
    assert run(capsys, *argv)[0] == 0
    doc = json.loads((tmp_path / "scene.noisy.000.nlf.json").read_text())
    assert doc["result"]["samples"] is None
    assert "samples_file" not in doc
    assert not list(tmp_path.glob("*.npz"))
    assert report.load_result(tmp_path / "scene.noisy.000.nlf.json").samples is None
    assert run(capsys, *argv, "--keep-samples")[0] == 0
    doc = json.loads((tmp_path / "scene.noisy.000.nlf.json").read_text())
    assert doc["result"]["samples"] is None
    assert doc["samples_file"] == "scene.noisy.000.samples.npz"
    got = report.load_result(tmp_path / "scene.noisy.000.nlf.json").samples
    want = estimate_nlf(read_image(noisy).array, rng=0,
                        options=EstimateOptions(components=5)).samples
    assert (got.channels, got.image_shape) == (want.channels, want.image_shape)
    np.testing.assert_array_equal(got.channel, want.channel)
    for name in ("intensity", "sigma", "count", "k_eff"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-7)


@pytest.mark.slow
def test_repeatability_same_camera_vs_other_camera(tmp_path, capsys):
    from camnoise.model import simulate

    rng = np.random.default_rng(99)
    paths = []
    for k in range(4):  # 5 shots: leave-one-out thresholds, one estimate per shot
        clean = make_scene((192, 256), rng=100 + k)
        noisy = simulate.simulate_noise(clean, crf=50, sigma_s=0.03, sigma_c=0.006, rng=rng)
        p = tmp_path / f"shot{k}.png"
        p.write_bytes(report.encode_png(noisy))
        paths.append(str(p))
    odd = simulate.simulate_noise(make_scene((192, 256), rng=200), crf=50, sigma_s=0.09,
                                  sigma_c=0.02, rng=rng)
    (tmp_path / "other.png").write_bytes(report.encode_png(odd))
    code, out, err = run(capsys, "repeatability", *paths, str(tmp_path / "other.png"),
                         "--out", str(tmp_path / "rep"), "--seed", "2", "--components", "5")
    assert code == 0, err
    assert "verdict: inconsistent" in out
    assert "shots that disagree with the others: other.png" in out
    assert "left out" in out
    doc = json.loads((tmp_path / "rep" / "repeatability.json").read_text())
    assert doc["result"]["outliers"] == [4]
    assert (tmp_path / "rep" / "repeatability.html").exists()


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory, simulated):
    """A generated calibration session (session.toml + frames, with its true camera)."""
    d = tmp_path_factory.mktemp("session") / "simcam"
    (d / "frames").mkdir(parents=True)
    for f in sorted(simulated.glob("scene.noisy.*.png")):
        shutil.copy(f, d / "frames" / f.name)
    (d / "session.toml").write_text(
        '[session]\nname = "simcam"\ncamera = "simulated"\nkind = "processed"\n'
        'frames = ["frames/*.png"]\n\n[measure]\nmin_pixels_per_bin = 50\n\n'
        '[truth]\ncrf = 50\nsigma_s = 0.03\nsigma_c = 0.006\ndemosaic = true\n'
    )
    return d


def test_simulated_stack_is_a_session(simulated, capsys):
    import tomllib

    cfg = tomllib.loads((simulated / "session.toml").read_text())
    assert cfg["session"]["frames"] == ["scene.noisy.*.png"]
    assert cfg["truth"] == {"crf": 50, "sigma_s": 0.03, "sigma_c": 0.006, "demosaic": True,
                            "nlf": "scene.stack_truth.json"}
    code, out, err = run(capsys, "stack", str(simulated), "--no-write", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["session"]["n_frames"] == 6
    assert doc["truth"]["method"] == "true"


def test_stack_on_a_session_reports_its_truth(session_dir, capsys, tmp_path):
    code, out, err = run(capsys, "stack", str(session_dir), "--out", str(tmp_path))
    assert code == 0, err
    assert "simcam: stack NLF" in out
    assert "Session summary" in out
    doc = json.loads((tmp_path / "simcam.stack.json").read_text())
    assert doc["session"]["name"] == "simcam"
    st = StackNLF.from_dict(doc["result"])
    truth = NLF.from_dict(doc["truth"])
    ok = st.valid & np.isfinite(st.sigma) & (st.count >= 200)
    assert np.median(np.abs(st.sigma[ok] - truth.sigma[ok]) / truth.sigma[ok]) < 0.1
    assert not (session_dir / "results").exists()  # the CLI writes only into --out
    # a saved stack JSON is accepted in place of the session
    code, out2, err = run(capsys, "stack", str(tmp_path / "simcam.stack.json"), "--no-write")
    assert code == 0, err
    assert "measured over 6 frames" in out2


def test_compare_image_against_session(session_dir, capsys, tmp_path):
    image = session_dir / "frames" / "scene.noisy.000.png"
    code, out, err = run(capsys, "compare", str(image), str(session_dir), "--out",
                         str(tmp_path), "--components", "5")
    assert code == 0, err
    assert "scene.noisy.000.png vs simcam" in out
    assert "relative error" in out
    assert "verdict" in out
    doc = json.loads((tmp_path / "scene.noisy.000.compare.json").read_text())
    assert doc["kind"] == "compare"
    assert doc["result"]["type"] == "Comparison"
    assert len(doc["inputs"]) == 2
    assert (tmp_path / "scene.noisy.000.compare.html").exists()


@pytest.mark.slow
def test_estimate_on_shared_real_noisy_image(shared_data, capsys, tmp_path):
    from camnoise.io.readers import read_image

    pairs = shared_data / "real_pairs" / "nam_cbdnet"
    noisy = pairs / "Nam_patches" / "01_noise.png"
    gt = pairs / "Nam_patch_GT" / "01_gt.png"
    if not noisy.exists() or not gt.exists():
        pytest.skip("Nam real pair 01 not in the shared data")
    code, out, err = run(capsys, "estimate", str(noisy), "--out", str(tmp_path), "--json",
                         "--components", "5")
    assert code == 0, err
    est = NLF.from_dict(json.loads(out)["result"])
    assert est.channels == ("R", "G", "B")
    assert est.valid.sum() > 50
    resid = read_image(noisy).array - read_image(gt).array
    for c in range(3):
        true_sigma = float(np.std(resid[..., c]))
        got = float(est.sigma[c][est.valid[c]].mean())
        assert true_sigma / 3 < got < 3 * true_sigma


@pytest.mark.slow
def test_demo_runs_fresh_and_writes_report(tmp_path, capsys, monkeypatch):
    # A fresh install has no ../shared/data: point the data override at nothing.
    monkeypatch.setenv("CAMNOISE_SHARED_DATA", str(tmp_path / "no-data"))
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "demo", "--out", "demo")
    assert code == 0, err
    assert "true R" in out
    assert "R: RMS " in out
    d = tmp_path / "demo"
    for name in ("demo.json", "demo_nlf.png", "demo_noisy.png", "demo_report.html"):
        assert (d / name).exists()
    doc = json.loads((d / "demo.json").read_text())
    errs = doc["errors"]
    truth = NLF.from_dict(doc["truth"])
    for c in ("R", "G", "B"):
        # RMS error well below the noise level itself
        assert errs[c]["rms"] < 0.5 * truth.sigma[truth.channel_index(c)].mean()
    html = (d / "demo_report.html").read_text()
    assert html.count("data:image/png;base64,") >= 2


class _TTY:
    """A text stream that claims to be a terminal."""

    def __init__(self):
        self.parts = []

    def write(self, s):
        self.parts.append(s)
        return len(s)

    def flush(self):
        pass

    def isatty(self):
        return True

    def getvalue(self):
        return "".join(self.parts)


def test_progress_bar_only_on_a_terminal_and_not_with_quiet(scene_png, tmp_path):
    import io

    argv = ["simulate", str(scene_png), "--crf", "linear", "--sigma-s", "0.02", "--sigma-c",
            "0.01", "--frames", "3", "--out", str(tmp_path)]
    out, tty = io.StringIO(), _TTY()
    assert cli.main(argv, stdout=out, stderr=tty) == 0
    assert "simulate" in tty.getvalue()
    assert "0/3 [" in tty.getvalue()  # tqdm drew the bar
    out, tty = io.StringIO(), _TTY()
    assert cli.main([*argv, "--quiet"], stdout=out, stderr=tty) == 0
    assert tty.getvalue() == ""
    out, err = io.StringIO(), io.StringIO()  # not a terminal: no bar, only messages
    assert cli.main(argv, stdout=out, stderr=err) == 0
    assert "it/s" not in err.getvalue()
    assert "wrote" in err.getvalue()
    assert "true NLF of the simulated camera" in out.getvalue()


@pytest.mark.slow
def test_posterior_prints_bands(simulated, capsys, tmp_path):
    from camnoise.nlf import PosteriorNLF

    noisy = simulated / "scene.noisy.000.png"
    code, out, err = run(capsys, "posterior", str(noisy), "--out", str(tmp_path),
                         "--components", "5", "--credibility", "0.8")
    assert code == 0, err
    assert "80% band" in out
    doc = json.loads((tmp_path / "scene.noisy.000.nlf.json").read_text())
    post = PosteriorNLF.from_dict(doc["result"])
    assert post.credibility == 0.8
    assert np.all(post.lower <= post.upper)


@pytest.mark.parametrize("trick", ["nosuch/../in.png", "./sub/../in.png", "link.png", "hard.png"])
def test_never_overwrites_an_input_through_another_name(simulated, capsys, tmp_path,
                                                        monkeypatch, trick):
    """`-o nosuch/../in.png` (and symlinks, hard links) name the input: refuse, create nothing."""
    monkeypatch.chdir(tmp_path)
    src = tmp_path / "in.png"
    shutil.copy(simulated / "scene.noisy.000.png", src)
    (tmp_path / "sub").mkdir()
    os.symlink(src, tmp_path / "link.png")
    os.link(src, tmp_path / "hard.png")
    before = src.read_bytes()
    listing = sorted(p.name for p in tmp_path.iterdir())
    code, _, err = run(capsys, "denoise", "in.png", "--nlf",
                       str(simulated / "scene.true_nlf.json"), "-o", trick)
    assert code == 1
    assert "refusing to overwrite the input" in err
    assert src.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == listing  # no `nosuch/` created
