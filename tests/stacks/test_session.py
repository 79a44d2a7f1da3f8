"""Tests of camnoise.stacks.session: session.toml, MANIFEST, measure_session, resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from camnoise.errors import InvalidInputError, ReadError
from camnoise.stacks.session import load_manifest, load_session, measure_session, write_manifest
from camnoise.stacks.stack import StackInterrupted

cv2 = pytest.importorskip("cv2")
REPO = Path(__file__).resolve().parents[2]

TOML = """
[session]
name = "t"
camera = "test cam"
kind = "processed"
iso = 200
exposure = 0.01
frames = ["frames/*.png"]
notes = "unit test"

[measure]
drift = "none"
min_pixels_per_bin = 20
checkpoint_every = 2

[truth]
crf = "gamma2.2"
sigma_s = 0.02
sigma_c = 0.004
demosaic = false
"""


@pytest.fixture
def session_dir(tmp_path):
    from camnoise.model.simulate import simulate_noise

    rng = np.random.default_rng(31)
    scene = np.dstack([np.tile(np.linspace(0.15, 0.85, 256), (48, 1))] * 3)
    (tmp_path / "frames").mkdir()
    files = []
    for k in range(7):
        f = simulate_noise(
            scene,
            crf="gamma2.2",
            sigma_s=0.02,
            sigma_c=0.004,
            demosaic=False,
            quantize=None,
            rng=rng,
        )
        p = tmp_path / "frames" / f"f{k:02d}.png"
        cv2.imwrite(str(p), np.rint(f[:, :, ::-1] * 65535).astype(np.uint16))
        files.append(p)
    (tmp_path / "session.toml").write_text(TOML)
    write_manifest(tmp_path / "MANIFEST", files, tmp_path)
    return tmp_path


def test_measure_session_writes_results(session_dir):
    res = measure_session(session_dir)
    doc = json.loads((session_dir / "results" / "nlf.json").read_text())
    assert doc["schema_version"] == 1
    assert doc["session"]["camera"] == "test cam"
    assert doc["stack"]["type"] == "StackNLF"
    assert doc["stack"]["n_frames"] == 7
    assert res.written == (session_dir / "results" / "nlf.json",)  # the figure is the CLI's
    assert res.to_dict() == doc
    assert res.stack.meta["frames"][0] == "frames/f00.png"
    assert res.summary["truth_coverage"] > 0.85
    assert res.summary["truth_median_rel_error"] < 0.03
    assert not (session_dir / "results" / ".checkpoint.npz").exists()


def test_interrupted_session_resumes_identically(session_dir, tmp_path_factory):
    full = measure_session(session_dir, write=False)
    with pytest.raises(StackInterrupted):
        measure_session(session_dir, stop_after=3)
    assert (session_dir / "results" / ".checkpoint.npz").exists()
    resumed = measure_session(session_dir)
    for name in ("sigma", "lower", "upper", "count", "valid", "fpn_sigma"):
        np.testing.assert_array_equal(getattr(resumed.stack, name), getattr(full.stack, name))
    assert resumed.stack.n_frames == 7  # nothing lost or counted twice


def test_manifest_mismatch(session_dir):
    man = session_dir / "MANIFEST"
    reg = load_manifest(man)
    assert len(reg) == 7
    first = next(iter(reg))
    man.write_text(man.read_text().replace(reg[first], "0" * 64))
    with pytest.raises(ReadError, match="does not match MANIFEST"):
        measure_session(session_dir)


@pytest.mark.parametrize(("text", "match"), [
    ("frames/f00.png abc\n", r"MANIFEST, line 1: entry 'frames/f00.png' has an"),
    ("# c\nonly-one-field\n", "MANIFEST, line 2"),
])
def test_manifest_parse_errors(text_file, text, match):
    with pytest.raises(ReadError, match=match):
        load_manifest(text_file("MANIFEST", text))


def test_missing_session_toml(tmp_path):
    with pytest.raises(ReadError, match=r"no session\.toml"):
        load_session(tmp_path)


@pytest.mark.parametrize(("text", "error", "match"), [
    ("[session\n", ReadError, "invalid TOML"),
    ('[session]\nkind = "jpeg"\nframes = ["*.png"]\n', InvalidInputError, "kind"),
    ('[session]\nframes = ["*.png"]\nemva = "x.txt"\n', InvalidInputError, "exactly one"),
    ('[session]\nframes = ["*.png"]\n[measure]\nspeed = 3\n', InvalidInputError, "unknown"),
    ('[session]\nframes = ["frames/*.png"]\n', ReadError, "matches no file"),
])
def test_session_toml_errors(text_file, text, error, match):
    with pytest.raises(error, match=match):
        load_session(text_file("session.toml", text).parent)


def test_shipped_sessions_parse():
    s = REPO / "calib_sessions"
    assert (s / "emva1288_ccd" / "README.md").exists()
    assert (s / "example_sim" / "README.md").exists()
    toml = (s / "example_sim" / "session.toml").read_text()
    assert "[truth]" in toml
    reg = load_manifest(s / "emva1288_ccd" / "MANIFEST")
    assert len(reg) == 301


@pytest.mark.shared_data
def test_emva_session(shared_data, monkeypatch, tmp_path):
    d = tmp_path / "emva"
    d.mkdir()
    src = REPO / "calib_sessions" / "emva1288_ccd"
    (d / "session.toml").write_text((src / "session.toml").read_text())
    monkeypatch.setenv("CAMNOISE_SHARED_DATA", str(shared_data))
    res = measure_session(d, verify=False)
    assert res.emva.K == pytest.approx(0.28, rel=0.01)
    st = res.stack
    assert st.valid[0].sum() >= 30
    # pair variances of the steps in normalized units
    v = st.valid[0]
    model = res.emva.to_nlf().sigma[0]
    np.testing.assert_allclose(st.sigma[0][v][1:], model[v][1:], rtol=0.1)
    doc = json.loads((d / "results" / "nlf.json").read_text())
    assert doc["emva"]["K"] == pytest.approx(res.emva.K)


@pytest.mark.parametrize("n_frames", [8, 30])
def test_simulated_session_intervals_cover_their_truth(tmp_path, n_frames):
    # `camnoise simulate --frames N` on a textured, demosaiced scene in 8-bit frames: the
    # stack's 95 % intervals cover the truth the simulator wrote in 93-97 % of bins
    # (CBSD68 and the demo scene, 8 and 30 frames: tools/results/stacks-emva.md); the
    # smooth-region NLF the session held before covered 55-74 % of them here.
    import io

    from camnoise.cli import main
    from camnoise.outputs.demo import make_scene
    from camnoise.outputs.report import encode_png

    scene = tmp_path / "scene.png"
    scene.write_bytes(encode_png(make_scene((160, 240), rng=3)))
    sess = tmp_path / "sess"
    assert main(["simulate", str(scene), "--crf", "59", "--sigma-s", "0.1", "--sigma-c",
                 "0.04", "--frames", str(n_frames), "--out", str(sess), "-q"],
                stdout=io.StringIO()) == 0
    res = measure_session(sess, write=False)
    assert 0.9 <= res.summary["truth_coverage"] <= 0.985
    assert res.summary["truth_median_rel_error"] < 0.035


@pytest.mark.parametrize("n_frames", [8, 30])
def test_simulated_stack_intervals_cover_their_truth_in_93_to_97_percent(n_frames):
    # The frames `camnoise simulate --frames N` writes (8-bit, demosaiced, CRF 59 with
    # σs 0.06, σc 0.01) of the demo scene, four seeds: the stack's 95 % intervals cover the
    # truth the simulator writes in 93-97 % of the valid bins, pooled over the seeds (one
    # session's ~400 bins spread ±2 % binomially; tools/results/stacks-emva.md).
    from camnoise import measure_stack_nlf
    from camnoise.model.simulate import simulate_stack
    from camnoise.model.stack_truth import stack_truth
    from camnoise.outputs.demo import make_scene

    scene = make_scene((160, 240), rng=3)
    camera = {"crf": 59, "sigma_s": 0.06, "sigma_c": 0.01, "n_frames": n_frames}
    truth = stack_truth(scene, **camera)
    inside = total = 0
    for seed in range(4):
        frames = (np.rint(f * 255).astype(np.uint8)
                  for f in simulate_stack(scene, **camera, rng=seed))
        res = measure_stack_nlf(frames, prefetch=False)
        v = res.valid & truth.valid
        inside += int(((res.lower <= truth.sigma) & (truth.sigma <= res.upper) & v).sum())
        total += int(v.sum())
    assert total > 1000
    assert 0.93 <= inside / total <= 0.97
