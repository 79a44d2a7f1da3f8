"""Per-channel confidence of a single-image estimate: texture is not noise."""

import json

import numpy as np
import pytest

from camnoise import NLF, cli, estimate_nlf
from camnoise.batch.jobs import _confidence
from camnoise.errors import InvalidInputError
from camnoise.model.simulate import simulate_noise, true_nlf
from camnoise.nlf import NoiseSamples
from camnoise.outputs import report
from camnoise.outputs.demo import make_scene
from camnoise.single.confidence import Confidence, channel_measures, confidence_warning


def fine_texture(rows=256, cols=384):
    """A clean, noise-free colour image of fine texture over an intensity ramp.

    Every block holds the same periodic pattern (periods of 3-6 pixels, which no
    quadratic fit removes), common to R, G and B up to a gain and offset: to
    block statistics alone it is a stationary "noise" of about 12 DN.
    """
    r, c = np.mgrid[0:rows, 0:cols]
    base = 0.15 + 0.7 * c / (cols - 1)
    tex = (0.08 * np.sin(2 * np.pi * r / 3.1) * np.sin(2 * np.pi * c / 4.3)
           + 0.05 * np.sin(2 * np.pi * (r + c) / 5.7))
    img = np.clip(base + tex, 0, 1)
    return np.stack([img, 0.9 * img + 0.05, 0.8 * img + 0.1], axis=-1)


@pytest.fixture(scope="module")
def noisy_scene():
    """A piecewise-smooth scene with the Table-1 camera's noise (known NLF)."""
    clean = make_scene((256, 384), rng=5)
    return simulate_noise(clean, crf=59, sigma_s=0.10, sigma_c=0.04, rng=6)


@pytest.fixture(scope="module")
def texture_estimate():
    return estimate_nlf(fine_texture(), rng=0)


def test_simulated_noise_on_smooth_scene_is_high(noisy_scene):
    est = estimate_nlf(noisy_scene, rng=0)
    truth = true_nlf(59, 0.10, 0.04, demosaic=True)
    # the estimate is right, and the confidence says so
    rel = np.median(est.sigma[est.valid] / truth.sigma[est.valid] - 1)
    assert abs(rel) < 0.1
    conf = Confidence.from_dict(est.confidence)
    assert conf.labels == ("high", "high", "high")
    assert min(conf.score) >= 0.9
    assert conf.warning() is None
    assert all(not r for r in conf.reasons)


def test_clean_fine_texture_is_low(texture_estimate):
    # the estimator reads the texture as ~12 DN of noise: the confidence must say it cannot
    # tell (the texture is shared by the three channels, camera noise is not)
    est = texture_estimate
    assert float(np.median(est.sigma[est.valid])) * 255 > 5
    conf = Confidence.from_dict(est.confidence)
    assert conf.labels == ("low", "low", "low")
    assert conf.label == "low"
    assert min(conf.measures["shared"]) > 0.95
    line = confidence_warning(est.confidence)
    assert line is not None
    assert "\n" not in line
    assert "channels R, G, B" in line
    assert "texture" in line


def test_grey_image_gets_one_confidence_per_channel(noisy_scene):
    grey = np.repeat(noisy_scene.mean(axis=2, keepdims=True), 3, axis=2)
    est = estimate_nlf(grey, rng=0)
    conf = Confidence.from_dict(est.confidence)
    assert conf.channels == ("R", "G", "B")
    assert len(set(conf.score)) == 1  # one solved channel stands for the three
    assert conf.measures["shared"] == (0.0, 0.0, 0.0)  # no cross-channel test on grey


def test_confidence_json_round_trip(texture_estimate):
    back = NLF.from_json(texture_estimate.to_json())
    assert back.confidence == texture_estimate.confidence
    c = Confidence.from_dict(back.confidence)
    assert Confidence.from_dict(json.loads(json.dumps(c.to_dict()))) == c


def test_old_json_without_confidence_loads(texture_estimate):
    d = texture_estimate.to_dict()
    d.pop("confidence")
    back = NLF.from_dict(d)
    assert back.confidence is None
    assert confidence_warning(back.confidence) is None
    assert "confidence" not in report.result_section(back, "T", figures=False).table


def test_scale_is_neutral_when_small_blocks_are_flat():
    # the smallest blocks all flat (σ̂ = 0, a noise-free border): no ratio, no division by 0
    n = 8
    count = np.array([256.0] * n + [1024.0] * n)
    sigma = np.array([0.0] * n + [0.02] * n)
    s = NoiseSamples(np.full(2 * n, 0.5), sigma, count, np.zeros(2 * n, int), count / 2)
    m = channel_measures(s, s, np.full(256, 0.02), np.ones(256, bool), 0, (16, 24, 32))
    assert m["scale"] == 1.0
    assert np.isfinite(list(m.values())).all()


@pytest.mark.parametrize("bad", [[], {"channels": ["R"]}, {"channels": ["R"], "score": "x"}])
def test_confidence_from_bad_dict(bad):
    with pytest.raises(InvalidInputError, match=r"Confidence\.from_dict"):
        Confidence.from_dict(bad)


def test_table_shows_confidence_and_warning(texture_estimate):
    text = report.result_section(texture_estimate, "T", figures=False).table
    assert "confidence (texture vs noise): R low" in text
    assert "warning: low confidence in channels R, G, B" in text


def test_cli_warns_once_on_texture_and_exits_0(tmp_path, capsys):
    png = tmp_path / "texture.png"
    png.write_bytes(report.encode_png(fine_texture()))
    code = cli.main(["estimate", str(png), "--no-write", "--json"])
    out, err = capsys.readouterr()
    assert code == 0
    warn = [ln for ln in err.splitlines() if "low confidence" in ln]
    assert len(warn) == 1
    assert warn[0].startswith("camnoise: warning: texture.png: low confidence in channels")
    doc = json.loads(out)
    assert doc["result"]["confidence"]["label"] == "low"


def test_cli_quiet_about_noisy_scene(tmp_path, capsys, noisy_scene):
    png = tmp_path / "noisy.png"
    png.write_bytes(report.encode_png(noisy_scene))
    code = cli.main(["estimate", str(png), "--no-write"])
    out, err = capsys.readouterr()
    assert code == 0
    assert "low confidence" not in err
    assert "confidence (texture vs noise): R high" in out


def test_report_shows_confidence(tmp_path, capsys, texture_estimate):
    doc = report.make_document("estimate", texture_estimate, inputs=[], command=["test"],
                               method="liu2006", params={})
    saved = report.write_json(tmp_path / "t.nlf.json", doc)
    html = tmp_path / "report.html"
    code = cli.main(["report", str(saved), "-o", str(html)])
    out, _ = capsys.readouterr()
    assert code == 0
    assert "warning: low confidence in channels R, G, B" in out
    assert "low confidence in channels R, G, B" in html.read_text()


@pytest.mark.parametrize(("measured", "expect"), [
    (None, "high"), ("high", "high"), ("medium", "medium"), ("low", "low"), ("bogus", "high"),
])
def test_batch_confidence_takes_the_lower_label(measured, expect):
    assert _confidence(True, 0.8, None, measured) == expect
    assert _confidence(False, 0.8, None, measured) == "low"


@pytest.mark.shared_data
def test_clean_textured_photo_is_low_or_at_the_floor(shared_data):
    # CBSD68 101085: a clean, texture-heavy photo that reads ~11 DN of "noise"
    from camnoise.io import read_image

    p = shared_data / "images" / "CBSD68" / "101085.png"
    if not p.exists():
        pytest.skip(f"{p} not in the shared data")
    est = estimate_nlf(read_image(p).array, rng=0)
    sigma_dn = float(np.median(est.sigma[est.valid])) * 255
    conf = Confidence.from_dict(est.confidence)
    assert conf.label == "low" or sigma_dn < 2.0


def test_texture_is_named_only_on_texture_evidence():
    # a low score from the cross-channel correlation alone (processed phone noise reads
    # 0.5 there) must not tell the user the noise is texture; blocks far above the
    # curve (clean images: 2.3-3.7x) do
    def conf(excess: float) -> Confidence:
        return Confidence(channels=("R",), score=(0.1,), labels=("low",),
                          measures={"support": (0.5,), "texture": (0.1,), "excess": (excess,),
                                    "scale": (1.0,), "shared": (0.85,)},
                          reasons=(("even the least textured blocks are 0.85 correlated",),))
    assert "texture rather than noise" not in conf(1.5).warning()
    assert "may be off" in conf(1.5).warning()
    assert "texture rather than noise" in conf(3.0).warning()
