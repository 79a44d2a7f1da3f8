"""The plugin template (examples/camnoise-plugin-template), installed as a user would.

CI installs it with ``pip install ./examples/camnoise-plugin-template`` after
camnoise (.ci/run); elsewhere these tests skip and say so.
"""

from __future__ import annotations

import numpy as np
import pytest
from plugin_cases import noisy_png, run_cli, run_json

from camnoise import plugins
from camnoise.io import read_image

template = pytest.importorskip(
    "camnoise_plugin_template",
    reason="the template plugin is not installed "
           "(pip install ./examples/camnoise-plugin-template)")


@pytest.fixture(autouse=True)
def _installed():
    plugins.clear_cache()
    if "template" not in plugins.names("estimator"):
        pytest.skip("camnoise_plugin_template imports but its entry points are not installed")


def test_template_is_listed_with_its_package():
    _rc, out, _err = run_cli("plugins", "--json")
    import json

    by = {(p["group"], p["name"]): p for p in json.loads(out)["plugins"]}
    for key in (("camnoise.estimators", "template"), ("camnoise.readers", "toyimg"),
                ("camnoise.exporters", "csv")):
        assert by[key]["package"] == "camnoise-plugin-template"
        assert by[key]["loaded"] is True
        assert by[key]["version"] == "0.1.0"


def test_estimate_method_template_finds_the_known_sigma(tmp_path):
    p = tmp_path / "ramp.png"
    noisy_png(p, sigma=0.03, shape=(128, 160))
    doc = run_json("estimate", "--method", "template", str(p), "--no-write")
    assert doc["result"]["method"] == "template.laplacian-mad"
    sig = np.asarray(doc["result"]["sigma"])
    np.testing.assert_allclose(sig, 0.03, rtol=0.06)


def test_made_up_format_is_read_through_the_template_reader(tmp_path):
    rng = np.random.default_rng(5)
    data = rng.integers(0, 65536, size=(40, 48, 3), dtype=np.uint16)
    p = template.write_toyimg(tmp_path / "x.toyimg", data)
    frame = read_image(p)
    assert frame.meta["format"] == "toyimg"
    np.testing.assert_array_equal(frame.data, data)
    np.testing.assert_allclose(frame.array, data / 65535.0, rtol=0, atol=1e-15)
    # Found by its magic bytes too, under another suffix.
    q = tmp_path / "x.bin"
    q.write_bytes(p.read_bytes())
    assert read_image(q).meta["format"] == "toyimg"
    # And used by the CLI: the same estimate as from the PNG holding the same samples.
    png = tmp_path / "ramp.png"
    noisy_png(png)
    import cv2

    q16 = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[:, :, ::-1].copy()
    toy = template.write_toyimg(tmp_path / "ramp.toyimg", q16)
    a = run_json("estimate", "--method", "template", str(toy), "--no-write")["result"]
    b = run_json("estimate", "--method", "template", str(png), "--no-write")["result"]
    assert a["sigma"] == b["sigma"]


def test_corrupt_made_up_file_is_a_read_error(tmp_path):
    p = tmp_path / "bad.toyimg"
    p.write_bytes(template.MAGIC + b"4 4 3\n" + b"\x00" * 7)
    rc, _, err = run_cli("estimate", str(p), "--no-write")
    assert rc == 1
    assert "corrupt .toyimg" in err


def test_csv_exporter_writes_a_saved_estimate(tmp_path):
    p = tmp_path / "ramp.png"
    noisy_png(p, sigma=0.03, shape=(128, 160))
    rc, _, err = run_cli("estimate", "--method", "template", str(p), "--out", str(tmp_path),
                         "-q")
    assert rc == 0, err
    (src,) = tmp_path.glob("*.nlf.json")
    rc, _, err = run_cli("export", str(src), "--format", "csv", "-o", str(tmp_path / "n.csv"))
    assert rc == 0, err
    rows = (tmp_path / "n.csv").read_text().splitlines()
    assert rows[0] == "intensity,R,G,B"
    assert len(rows) == 257  # the flat curve is valid in every bin
    np.testing.assert_allclose([float(v) for v in rows[1].split(",")[1:]], 0.03, rtol=0.06)
    rc, _, err = run_cli("export", str(src), "--format", "csv", "-o", str(src))
    assert rc == 1
    assert "refusing to overwrite" in err
