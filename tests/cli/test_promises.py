"""The CLI's promises, each tried on every command, and what a new user runs into.

The estimators are replaced by a fast stand-in where the test is about the
command line and not about estimation (``fake_estimator``); stacks, the
simulator and the readers are the real ones.
"""

import importlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from camnoise import cli
from camnoise.cli.parser import COMMANDS
from camnoise.nlf import NLF, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs import report
from camnoise.outputs.demo import make_scene

REPO = Path(__file__).resolve().parents[2]
# Every command module now, so that the stand-ins below replace what each has imported.
for _module, _help in COMMANDS.values():
    importlib.import_module(f"camnoise.cli.{_module}")


def _replace(monkeypatch, module, name, fn):
    """Replace ``module.name`` and every camnoise module's binding of the same function."""
    old = getattr(module, name)
    for mod in [m for k, m in sys.modules.items() if k.startswith("camnoise") and m]:
        for attr, value in list(vars(mod).items()):
            if value is old:
                monkeypatch.setattr(mod, attr, fn)


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _fake_nlf(image, *, rng=None, **_kw):
    a = np.asarray(image)
    c = 1 if a.ndim == 2 or a.shape[2] == 1 else a.shape[2]
    x = bin_centers()
    sigma = np.tile(0.004 + 0.01 * x, (c, 1))
    return NLF(x, sigma, np.ones(sigma.shape, bool),
               channels=("Y",) if c == 1 else ("R", "G", "B"), method="fake")


def _fake_posterior(image, *, credibility=0.9, sampler=None, **kw):
    keep_draws = True if sampler is None else sampler.keep_draws
    m = _fake_nlf(image)
    draws = np.stack([m.sigma * f for f in np.linspace(0.9, 1.1, 40)])
    return PosteriorNLF(m.intensity, m.sigma, 0.9 * m.sigma, 1.1 * m.sigma, credibility, m,
                        channels=m.channels, draws=draws if keep_draws else None)


@pytest.fixture
def fake_estimator(monkeypatch):
    import camnoise.single.estimate as est
    import camnoise.single.posterior as post

    _replace(monkeypatch, est, "estimate_nlf", _fake_nlf)
    _replace(monkeypatch, post, "sample_posterior", _fake_posterior)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Four simulated frames of a small scene (a session with known truth)."""
    d = tmp_path_factory.mktemp("sim")
    scene = d.parent / f"{d.name}-scene.png"
    scene.write_bytes(report.encode_png(make_scene((64, 96), rng=5)))
    code = cli.main(["simulate", str(scene), "--crf", "linear", "--sigma-s", "0.02",
                     "--sigma-c", "0.01", "--frames", "4", "--out", str(d), "-q"])
    assert code == 0
    return d


@pytest.fixture(scope="module")
def docs(sim, tmp_path_factory):
    """A stack JSON and the true NLF of the simulated frames."""
    d = tmp_path_factory.mktemp("docs")
    frames = sorted(sim.glob("*.noisy.*.png"))
    assert cli.main(["stack", *map(str, frames), "--out", str(d), "-q"]) == 0
    return {"stack": next(d.glob("*.stack.json")), "truth": next(sim.glob("*.true_nlf.json")),
            "frame": frames[0], "frames": frames}


def _argv(cmd, sim, docs, *, out):
    """A working command line for ``cmd`` writing into ``out`` (a directory)."""
    frame = docs["frame"]
    return {
        "estimate": ["estimate", frame, "--out", out],
        "posterior": ["posterior", frame, "--out", out],
        "stack": ["stack", *docs["frames"][:3], "--out", out],
        "compare": ["compare", frame, docs["stack"], "--out", out],
        "repeatability": ["repeatability", *docs["frames"], "--threshold", "0.2", "--out", out],
        "simulate": ["simulate", frame, "--crf", "linear", "--sigma-s", "0.01", "--sigma-c",
                     "0.01", "--out", out],
        "demo": ["demo", "--out", out],
        "denoise": ["denoise", frame, "--nlf", docs["truth"], "--out", out],
        "edges": ["edges", frame, "--nlf", docs["truth"], "--out", out],
        "report": ["report", docs["stack"], "--out", out],
    }[cmd]


COMMANDS = ["estimate", "posterior", "stack", "compare", "repeatability", "simulate", "demo",
            "denoise", "edges", "report"]


def _no_work(monkeypatch):
    """Make every command's work fail loudly: nothing may run before outputs are checked."""
    import camnoise.apply as filters
    import camnoise.model.simulate as simulate
    import camnoise.outputs.demo as demo
    import camnoise.single.estimate as est
    import camnoise.single.posterior as post
    import camnoise.stacks.stack as stack

    def boom(*_a, **_k):
        msg = "the work started before the outputs were checked"
        raise AssertionError(msg)

    for mod, name in ((est, "estimate_nlf"), (post, "sample_posterior"),
                      (stack, "measure_stack_nlf"), (simulate, "simulate_noise"),
                      (demo, "run_demo"), (filters, "denoise_bilateral"),
                      (filters, "detect_edges"), (report, "render_html")):
        _replace(monkeypatch, mod, name, boom)


# --------------------------------------------------------------------------- outputs first
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs Linux /proc")
@pytest.mark.parametrize("cmd", COMMANDS)
def test_an_unwritable_out_fails_before_the_work(cmd, sim, docs, capsys, monkeypatch):
    _no_work(monkeypatch)
    code, out, err = run(capsys, *_argv(cmd, sim, docs, out="/proc/camnoise-no-such-dir"))
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("camnoise: error: --out: cannot write into /proc/camnoise")
    assert out == ""


@pytest.mark.parametrize("cmd", ["denoise", "edges", "report"])
def test_an_unwritable_output_file_fails_before_the_work(cmd, sim, docs, capsys, monkeypatch):
    _no_work(monkeypatch)
    argv = _argv(cmd, sim, docs, out="unused")[:-2]
    name = "r.html" if cmd == "report" else "x.png"
    code, _, err = run(capsys, *argv, "-o", f"/proc/camnoise-no-such-dir/{name}")
    assert code == 1
    assert "camnoise: error: -o: cannot write into /proc/camnoise-no-such-dir" in err


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if c != "demo"])
def test_never_over_an_input(cmd, sim, docs, capsys, tmp_path, monkeypatch):
    """README: outputs are never written over an input, whatever the output path says."""
    _no_work(monkeypatch)
    argv = _argv(cmd, sim, docs, out="unused")[:-2]
    victim = Path(argv[1])
    before = victim.read_bytes()
    # --out naming an input file
    code, _, err = run(capsys, *argv, "--out", victim)
    assert code == 1
    assert "not a directory" in err
    if cmd in ("denoise", "edges", "report"):
        # -o naming an input through a detour that does not exist yet
        monkeypatch.chdir(victim.parent)
        code, _, err = run(capsys, *argv, "-o", f"nosuch/../{victim.name}")
        assert code == 1
        assert "refusing to overwrite the input" in err
        assert not (victim.parent / "nosuch").exists()
    assert victim.read_bytes() == before


def test_an_input_named_like_a_planned_output_is_refused(capsys, tmp_path, monkeypatch):
    """Estimating a.png and a.nlf.png into their folder would write a.nlf.png over an input."""
    _no_work(monkeypatch)
    src = tmp_path / "a.png"
    src.write_bytes(report.encode_png(make_scene((64, 64), rng=1)))
    victim = tmp_path / "a.nlf.png"
    victim.write_bytes(src.read_bytes())
    before = victim.read_bytes()
    code, _, err = run(capsys, "estimate", src, victim, "--out", tmp_path)
    assert code == 1
    assert "refusing to overwrite the input" in err
    assert victim.read_bytes() == before


# --------------------------------------------------------------------------- --json
@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_command_prints_json(cmd, sim, docs, capsys, tmp_path, fake_estimator):
    """README: every command has --json; stdout then holds one JSON document."""
    code, out, err = run(capsys, *_argv(cmd, sim, docs, out=tmp_path / "o"), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["schema"] == report.REPORT_SCHEMA
    assert doc["kind"] == {"posterior": "estimate", "denoise": "denoised"}.get(cmd, cmd)


# --------------------------------------------------------------------------- exit codes
@pytest.mark.parametrize("cmd", COMMANDS)
def test_a_bad_flag_is_exit_2_with_the_sub_command_usage(cmd, sim, docs, capsys, monkeypatch):
    _no_work(monkeypatch)
    code, _out, err = run(capsys, *_argv(cmd, sim, docs, out="unused"), "--no-such-flag")
    assert code == 2
    assert err.startswith(f"usage: camnoise {cmd} ")
    assert f"camnoise {cmd}: error: unrecognized arguments: --no-such-flag" in err


def _corrupt_png(path):
    import struct
    import zlib

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))

    ihdr = struct.pack(">IIBBBBB", 64, 64, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", b"not zlib data" * 8) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if c not in ("demo", "report")])
def test_a_corrupt_input_is_exit_1_with_one_line(cmd, sim, docs, capfd, tmp_path,
                                                 fake_estimator):
    bad = _corrupt_png(tmp_path / "bad.png")
    argv = [str(a) for a in _argv(cmd, sim, docs, out=tmp_path / "o")]
    if cmd == "stack":
        argv[1:3] = [str(bad), str(docs["frames"][0])]
    elif cmd == "repeatability":
        argv[1] = str(bad)
    else:
        argv[1] = str(bad)
    code = cli.main(argv)
    _out, err = capfd.readouterr()
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # no 'libpng error:' line from the decoder
    assert lines[0].startswith("camnoise: error:")
    assert "bad.png" in lines[0]


def test_report_on_a_non_camnoise_json_is_one_error(capsys, tmp_path):
    p = tmp_path / "x.json"
    p.write_text('{"hello": 1}')
    code, _, err = run(capsys, "report", p, "--out", tmp_path)
    assert code == 1
    assert err.count("error") == 1
    assert "no document camnoise wrote" in err


# --------------------------------------------------------------------------- inputs
def test_simulate_a_greyscale_image(capsys, tmp_path):
    grey = tmp_path / "grey.png"
    grey.write_bytes(report.encode_png(make_scene((64, 64), rng=2)[..., 1]))
    code, out, err = run(capsys, "simulate", grey, "--crf", "linear", "--sigma-s", "0.02",
                         "--sigma-c", "0.01", "--out", tmp_path, "--json")
    assert code == 0, err
    truth = NLF.from_dict(json.loads(out)["result"])
    assert truth.channels == ("Y",)
    from camnoise.io.readers import read_image

    noisy = read_image(tmp_path / "grey.noisy.png")
    assert noisy.shape == (64, 64)
    assert "greyscale" in err


def test_scene_linear_exr_from_the_cli(shared_data, capsys, fake_estimator):
    exr = shared_data / "exr" / "openexr-images"
    code, _, err = run(capsys, "estimate", exr / "ScanLines" / "Cannon.exr", "--no-write")
    assert code == 0, err
    assert "white point" in err
    code, _, err = run(capsys, "estimate", exr / "ScanLines" / "Cannon.exr", "--no-write",
                       "--exposure", "-2")
    assert code == 0, err
    assert "white point" not in err
    code, _, err = run(capsys, "estimate", exr / "TestImages" / "BrightRingsNanInf.exr",
                       "--no-write")
    assert code == 1
    assert "--nonfinite clip" in err
    assert "nonfinite='keep'" not in err
    code, _, err = run(capsys, "estimate", exr / "TestImages" / "BrightRingsNanInf.exr",
                       "--no-write", "--nonfinite", "clip")
    assert code == 0, err


def test_12_bit_data_in_a_16_bit_png_names_the_flag(capsys, tmp_path, fake_estimator):
    import cv2

    img = np.rint(make_scene((64, 64), rng=4)[..., 1] * 4095).astype(np.uint16)
    p = tmp_path / "twelve.png"
    cv2.imwrite(str(p), img)
    code, _, err = run(capsys, "estimate", p, "--no-write")
    assert code == 0, err
    assert "pass --bit-depth 12" in err
    code, _, err = run(capsys, "estimate", p, "--no-write", "--bit-depth", "12")
    assert code == 0, err
    assert "warning" not in err


# --------------------------------------------------------------------------- report
def test_report_renders_every_json_camnoise_writes(sim, docs, capsys, tmp_path,
                                                   fake_estimator):
    out = tmp_path / "o"
    frame = docs["frame"]
    assert run(capsys, "compare", frame, docs["stack"], "--out", out)[0] == 0
    assert run(capsys, "repeatability", *docs["frames"], "--threshold", "0.2", "--out",
               out)[0] == 0
    assert run(capsys, "posterior", frame, "--out", out, "--keep-draws")[0] == 0
    assert run(capsys, "demo", "--out", out)[0] == 0
    assert run(capsys, "stack", *docs["frames"], "--dng", "--out", out)[0] == 0
    files = sorted(out.glob("*.json"))
    files.append(docs["truth"])
    kinds = {json.loads(p.read_text()).get("kind", "export") for p in files}
    assert {"compare", "repeatability", "estimate", "demo", "stack", "simulate"} <= kinds
    html = tmp_path / "all.html"
    code, text, err = run(capsys, "report", *files, "-o", html)
    assert code == 0, err
    page = html.read_text()
    for what in ("comparison with a reference", "repeatability across shots",
                 "posterior NLF", "stack NLF", "true NLF (simulated camera)",
                 "camera-profile export"):
        assert what in page
    assert "verdict:" in text


# --------------------------------------------------------------------------- outputs
@pytest.mark.parametrize(("suffix", "magic"), [(".jpg", b"\xff\xd8\xff"),
                                               (".tif", (b"II*\x00", b"MM\x00*")),
                                               (".png", b"\x89PNG")])
def test_denoise_writes_the_format_its_suffix_names(suffix, magic, docs, capsys, tmp_path):
    out = tmp_path / f"x{suffix}"
    code, _, err = run(capsys, "denoise", docs["frame"], "--nlf", docs["truth"], "-o", out)
    assert code == 0, err
    assert out.read_bytes().startswith(magic)


def test_denoise_refuses_a_suffix_it_cannot_write_before_the_work(docs, capsys, tmp_path,
                                                                  monkeypatch):
    _no_work(monkeypatch)
    code, _, err = run(capsys, "denoise", docs["frame"], "--nlf", docs["truth"], "-o",
                       tmp_path / "x.gif")
    assert code == 1
    assert "expected a suffix in" in err
    code, _, err = run(capsys, "denoise", docs["frame"], "--nlf", docs["truth"], "-o",
                       tmp_path / "x.jpg", "--bits", "16")
    assert code == 1
    assert "16-bit" in err
    assert not list(tmp_path.iterdir())


def test_repeated_estimates_do_not_share_a_report(docs, capsys, tmp_path, fake_estimator):
    a, b = docs["frames"][:2]
    assert run(capsys, "estimate", a, "--out", tmp_path)[0] == 0
    code, _, err = run(capsys, "estimate", b, "--out", tmp_path)
    assert code == 0
    assert "replacing" not in err
    reports = sorted(p.name for p in tmp_path.glob("*.report.html"))
    assert reports == [f"{a.stem}.report.html", f"{b.stem}.report.html"]
    code, _, err = run(capsys, "estimate", b, "--out", tmp_path)
    assert "replacing 3 files of an earlier run" in err


def test_a_batch_report_starts_with_a_summary_and_writes_csv(docs, capsys, tmp_path,
                                                             fake_estimator):
    frames = docs["frames"][:3]
    code, out, err = run(capsys, "estimate", *frames, "--out", tmp_path, "--csv")
    assert code == 0, err
    assert out.startswith("summary (3 images)")
    stem = f"{frames[0].stem}+2"
    page = (tmp_path / f"{stem}.report.html").read_text()
    assert page.index("<h2>Summary</h2>") < page.index(f"<h2>{frames[0].name}</h2>")
    rows = (tmp_path / f"{stem}.summary.csv").read_text().splitlines()
    assert rows[0].startswith("image,result,method,valid_bins")
    assert [r.split(",")[0] for r in rows[1:]] == [f.name for f in frames]
    med = float(rows[1].split(",")[rows[0].split(",").index("sigma_median_R")])
    assert med == pytest.approx(float(np.median(0.004 + 0.01 * bin_centers())), rel=1e-5)


def test_posterior_json_keeps_bands_not_draws(docs, capsys, tmp_path, fake_estimator):
    frame = docs["frame"]
    code, out, err = run(capsys, "posterior", frame, "--out", tmp_path)
    assert code == 0, err
    assert "σ R (DN) (90 % band)" in out
    doc = json.loads((tmp_path / f"{frame.stem}.nlf.json").read_text())
    assert doc["result"]["draws"] is None
    assert not list(tmp_path.glob("*.npz"))
    code, out, err = run(capsys, "posterior", frame, "--out", tmp_path, "--keep-draws")
    assert code == 0, err
    npz = tmp_path / f"{frame.stem}.draws.npz"
    assert npz.is_file()
    post = report.load_result(tmp_path / f"{frame.stem}.nlf.json")
    assert post.draws.shape == (40, 3, 256)
    np.testing.assert_allclose(post.draws[-1], 1.1 * post.map.sigma, rtol=1e-6)


# --------------------------------------------------------------------------- compare
def test_compare_against_a_known_nlf_and_a_one_channel_reference(docs, capsys, tmp_path,
                                                                  fake_estimator):
    code, out, err = run(capsys, "compare", docs["frame"], docs["truth"], "--no-write")
    assert code == 0, err
    assert "known NLF" in out
    assert "verdict:" in out
    assert "thresholds: agree if relative error <= 15%" in out
    # A one-channel reference: every estimate channel is paired with it, and the table
    # shows the reference for each pair (no '-' columns while the summary claims a match).
    t = NLF.from_dict(json.loads(docs["truth"].read_text())["result"])
    mono = tmp_path / "mono.json"
    y = NLF(t.intensity, t.sigma[1:2], t.valid[1:2], channels=("Y",), method="true")
    report.write_json(mono, report.make_document("simulate", y))
    code, out, err = run(capsys, "compare", docs["frame"], mono, "--no-write")
    assert code == 0, err
    assert "every estimate channel" in out
    rows = [ln.split() for ln in out.splitlines() if " vs Y " in ln]
    assert [r[0] for r in rows] == ["R", "G", "B"]
    assert all(int(r[3]) > 0 and float(r[4]) >= 0 for r in rows)  # bins and errors per pair
    code, out, err = run(capsys, "compare", docs["frame"], mono, "--no-write",
                         "--channel-map", "G=Y")
    assert code == 0, err
    assert "channels paired by channel_map" in out
    assert "G vs Y" in out
    assert "R vs Y" not in out


# --------------------------------------------------------------------------- sessions
def test_a_session_writes_into_itself_and_says_where_it_resumes(sim, capsys, tmp_path):
    import shutil

    from camnoise.stacks.session import measure_session
    from camnoise.stacks.stack import StackInterrupted

    d = tmp_path / "session"
    shutil.copytree(sim, d)
    readme = (REPO / "README.md").read_text()
    assert "writes `results/nlf.json` and `results/nlf.png` into the session" in readme
    with pytest.raises(StackInterrupted):
        measure_session(d, stop_after=2, write=False)
    code, _, err = run(capsys, "stack", d)
    assert code == 0, err
    assert "resuming from frame 2 of 4" in err
    assert (d / "results" / "nlf.json").is_file()
    assert (d / "results" / "nlf.png").is_file()
    first = report.load_result(d / "results" / "nlf.json")
    with pytest.raises(StackInterrupted):
        measure_session(d, stop_after=3, write=False)
    code, _out, err = run(capsys, "stack", d, "--no-resume", "--no-write")
    assert code == 0, err
    assert "resuming" not in err
    assert (d / "results" / ".checkpoint.npz").exists()  # --no-write: left as it was
    code, _out, err = run(capsys, "stack", d, "--no-resume")
    assert code == 0, err
    assert not (d / "results" / ".checkpoint.npz").exists()
    again = report.load_result(d / "results" / "nlf.json")
    np.testing.assert_array_equal(first.sigma, again.sigma)


def test_a_checkpoint_of_another_run_is_one_error_naming_no_resume(sim, capsys, tmp_path):
    import shutil

    from camnoise.errors import InvalidInputError
    from camnoise.stacks.checkpoint import read_progress
    from camnoise.stacks.session import load_session, measure_session
    from camnoise.stacks.stack import StackInterrupted

    d = tmp_path / "session"
    shutil.copytree(sim, d)
    ckpt = d / "results" / ".checkpoint.npz"
    assert read_progress(ckpt) is None
    with pytest.raises(StackInterrupted):
        measure_session(d, stop_after=3, write=False)
    progress, sess = read_progress(ckpt), load_session(d)
    assert (progress.n_done, progress.pass_no, len(progress.frames)) == (3, 1, 3)
    assert progress.matches(sess.frames, sess.measure)
    assert not progress.matches(sess.frames[::-1], sess.measure)
    with open(d / "session.toml", "a") as fh:  # other settings: another run's checkpoint
        fh.write("\n[measure]\nconfidence = 0.9\n")
    code, out, err = run(capsys, "stack", d)
    assert code == 1
    assert out == ""
    assert "checkpoint of another run" in err
    assert "--no-resume" in err
    assert run(capsys, "stack", d, "--no-resume")[0] == 0
    ckpt.write_bytes(b"not a checkpoint")
    with pytest.raises(InvalidInputError, match="unreadable"):
        read_progress(ckpt)


# --------------------------------------------------------------------------- conventions
def test_camnoise_out_is_ignored_by_git():
    lines = (REPO / ".gitignore").read_text().splitlines()
    assert "camnoise-out/" in lines


def test_subprocess_corrupt_png_prints_one_line(tmp_path):
    bad = _corrupt_png(tmp_path / "bad.png")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "camnoise", "edges", str(bad), "-o",
                        str(tmp_path / "e.png")], capture_output=True, text=True, env=env,
                       timeout=120, check=False)
    assert r.returncode == 1
    assert "libpng" not in r.stderr.replace("the decoder said: libpng", "")
    assert len(r.stderr.strip().splitlines()) == 1


class _TTY(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("cmd", ["denoise", "edges"])
def test_filters_show_a_progress_bar_on_a_terminal(cmd, docs, tmp_path):
    tty = _TTY()
    assert cli.main([cmd, str(docs["frame"]), "--nlf", str(docs["truth"]), "--out",
                     str(tmp_path)], stdout=io.StringIO(), stderr=tty) == 0
    assert "3/3 [" in tty.getvalue() or "0/3 [" in tty.getvalue()


def test_stack_json_reference_type_is_checked(docs, capsys, tmp_path):
    code, _, err = run(capsys, "stack", docs["truth"], "--no-write")
    assert code == 1
    assert "not a stack measurement" in err
    st = report.load_result(docs["stack"])
    assert isinstance(st, StackNLF)


@pytest.mark.parametrize("command", ["repeatability", "denoise"])
def test_raw_cfa_mode_is_not_offered_to_developed_image_commands(capsys, command, tmp_path):
    # These take developed RGB; estimate and posterior fit the sensor model with it.
    code, _, err = run(capsys, command, str(tmp_path / "a.dng"), "--raw-mode", "cfa")
    assert code == 2
    assert "--raw-mode" in err


def test_raw_cfa_mode_still_reads_stack_frames(shared_data, capsys, tmp_path, monkeypatch):
    import dataclasses

    from camnoise.cli import stack as stack_cli

    dng = shared_data / "raw" / "Blackmagic.dng"
    copy = tmp_path / "second.dng"
    copy.write_bytes(dng.read_bytes())
    real = stack_cli.read_stack

    def two_exposures(paths, **kw):  # the copy's pixels get a noise of their own
        for k, f in enumerate(real(paths, **kw)):
            noise = np.random.default_rng(k).integers(0, 2, f.data.shape, dtype=f.data.dtype)
            yield dataclasses.replace(f, data=f.data + noise) if k else f

    monkeypatch.setattr(stack_cli, "read_stack", two_exposures)
    code, out, err = run(capsys, "stack", str(dng), str(copy), "--raw-mode", "cfa", "--json",
                         "--no-write", "-q")
    # The stack is measured per CFA site: it does not fail on the four planes.
    assert code == 0, err
    doc = json.loads(out)
    assert len(doc["result"]["channels"]) == 4


# --------------------------------------------------------------------------- a new user's path
def test_the_same_image_twice_is_estimated_once_and_the_report_named_first_plus_n(
        docs, capsys, tmp_path, fake_estimator):
    a, b = docs["frames"][:2]
    code, out, err = run(capsys, "estimate", a, a, "--out", tmp_path, "--json")
    assert code == 0, err
    assert f"{a} is given more than once" in err
    assert len(json.loads(out)["inputs"]) == 1
    assert not list(tmp_path.glob("*-1.*"))
    # A failed first input does not name the report; a folder names it as a list does.
    bad = tmp_path / "eight.png"
    bad.write_bytes(b"not an image")
    code, _out, err = run(capsys, "estimate", bad, a, b, "--out", tmp_path / "o")
    assert code == 1
    assert [p.name for p in (tmp_path / "o").glob("*.report.html")] == [f"{a.stem}+1.report.html"]
    folder = tmp_path / "photos"
    folder.mkdir()
    for f in (a, b):
        (folder / f.name).write_bytes(f.read_bytes())
    assert run(capsys, "estimate", folder, "--out", tmp_path / "d")[0] == 0
    assert [p.name for p in (tmp_path / "d").glob("*.report.html")] == [f"{a.stem}+1.report.html"]


def test_export_refusals_are_short_and_say_why(docs, capsys, tmp_path, fake_estimator):
    frame = docs["frame"]
    assert run(capsys, "posterior", frame, "--out", tmp_path, "-q")[0] == 0
    post = next(tmp_path.glob("*.nlf.json"))
    for fmt in ("dng", "darktable"):
        code, _out, err = run(capsys, "export", post, "--format", fmt)
        assert code == 1
        assert len(err) < 600, err  # no array reprs
        assert err.count("\n") == 1, err
        assert "linear raw" in err  # why a developed image's NLF is no camera profile
    code, _out, err = run(capsys, "export", docs["stack"], "--format", "dng", "--out", tmp_path)
    assert code == 2
    assert "unrecognized arguments: --out" in err


def test_quiet_says_what_it_keeps(capsys):
    code = cli.main(["estimate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert code == 0
    assert "-q, --quiet" in text
    assert "warnings and errors are still shown" in text


def test_a_decompression_bomb_is_refused_with_its_pixel_count(capsys, tmp_path):
    import struct
    import zlib

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(b"\x89PNG\r\n\x1a\n"
                     + chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))
    code, _out, err = run(capsys, "estimate", bomb, "--no-write")
    assert code == 1
    assert "10,000,000,000 pixels" in err
    assert "limit of" in err
    assert "Assertion" not in err
    assert "OpenCV(" not in err


def test_honest_extreme_inputs_are_refused_for_what_they_are(capsys, tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    grey = tmp_path / "grey.png"  # flat grey plus σ = 0.5 DN: noise at the quantization step
    cv2.imwrite(str(grey), np.clip(np.round(128 + rng.normal(0, 0.5, (128, 128, 3))), 0, 255)
                .astype(np.uint8))
    code, _out, err = run(capsys, "estimate", grey, "--no-write")
    assert code == 1
    assert "at or below the quantization step" in err
    jpeg = tmp_path / "q10.jpg"  # compression removed the noise
    scene = make_scene((321, 481), rng=3) * 255 + rng.normal(0, 2, (321, 481, 3))
    cv2.imwrite(str(jpeg), np.clip(scene, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 10])
    code, _out, err = run(capsys, "estimate", jpeg, "--no-write")
    assert code == 1
    assert "compression" in err


# --------------------------------------------------------------------------- many images
def test_a_folder_streams_each_image_as_decoded(monkeypatch, capsys, tmp_path):
    # Each image's files are written before the next image is read, and the estimator gets
    # the image as decoded (8-bit stays uint8: no float64 copy of a large image); a
    # declared 12-bit depth arrives as float32 in [0, 1].
    import camnoise.single.estimate as est

    folder = tmp_path / "in"
    folder.mkdir()
    for k in range(3):
        (folder / f"img{k}.png").write_bytes(report.encode_png(make_scene((64, 80), rng=k)))
    out = tmp_path / "out"
    seen = []

    def spy(image, **kw):
        seen.append((np.asarray(image).dtype, sorted(p.name for p in out.glob("*.nlf.json"))))
        return _fake_nlf(image, **kw)

    _replace(monkeypatch, est, "estimate_nlf", spy)
    code, _, err = run(capsys, "estimate", folder, "--out", out, "-q")
    assert code == 0, err
    assert [d for d, _ in seen] == [np.uint8] * 3
    assert [names for _, names in seen] == [[], ["img0.nlf.json"], ["img0.nlf.json",
                                                                    "img1.nlf.json"]]
    doc = json.loads((out / "img2.nlf.json").read_text())
    assert doc["result"]["samples"] is None
    seen.clear()
    deep = tmp_path / "deep.png"
    deep.write_bytes(report.encode_png(make_scene((64, 80), rng=5) / 16, bits=16))
    assert run(capsys, "estimate", deep, "--no-write", "--bit-depth", "12")[0] == 0
    assert seen[0][0] == np.float32
