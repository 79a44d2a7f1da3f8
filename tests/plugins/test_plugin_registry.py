"""camnoise.plugins: the built-ins, entry points that add or override, broken plugins."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from plugin_cases import install_fake, noisy_png, run_cli, run_json

from camnoise import plugins
from camnoise.errors import CamnoiseError
from camnoise.io import read_image
from camnoise.nlf import StackNLF, bin_centers

BUILTINS = {
    "estimator": {"liu2006"},
    "reader": {"raster", "exr", "raw", "fits"},
    "exporter": {"darktable", "dng"},
}

BROKEN_EPS = """
    [camnoise.estimators]
    flat = broken_mod:flat
    importfails = broken_missing_dep:est
    wrongtype = broken_mod:wrong
    raises = broken_mod:raising
    [camnoise.readers]
    badreader = broken_mod:bad_reader
    warnreader = broken_mod:warn_reader
    [camnoise.exporters]
    badexport = broken_mod:bad_exporter
"""
BROKEN_MODULES = {
    "broken_missing_dep": "import a_dependency_that_is_not_installed\nest = None\n",
    "broken_mod": """
        def flat(image, *, rng=None, options=None):
            # a working estimator of the same package: one sigma per channel
            import numpy as np

            from camnoise.nlf import NLF, bin_centers

            a = np.asarray(getattr(image, "array", image), dtype=float)
            s = np.diff(a, axis=1).reshape(-1, a.shape[2]).std(axis=0) / np.sqrt(2.0)
            sig = np.repeat(s[:, None], 256, axis=1)
            return NLF(bin_centers(), sig, np.ones(sig.shape, bool), channels=("R", "G", "B"),
                       method="flat.diff")

        def wrong(image, *, rng=None, options=None):
            return {"sigma": 0.01}

        def raising(image, *, rng=None, options=None):
            raise ZeroDivisionError("the plugin divided by zero")

        class BadReader:
            suffixes = (".bad",)
            magic = ()
            def __call__(self, path, **options):
                return [[0.5]]

        bad_reader = BadReader()

        class WarnReader:
            suffixes = (".warn",)
            magic = ()
            def __call__(self, path, **options):
                import warnings

                import numpy as np

                from camnoise.errors import CamnoiseWarning
                from camnoise.io import Frame

                warnings.warn(f"{path.name}: dim data", CamnoiseWarning, stacklevel=2)
                return Frame(np.zeros((4, 4), np.uint16), 0.0, 1 / 65535, {})

        warn_reader = WarnReader()

        class BadExporter:
            kinds = ("StackNLF",)
            suffix = ".txt"
            def __call__(self, result, path, **meta):
                raise RuntimeError("exporter bug")

        bad_exporter = BadExporter()
    """,
}


@pytest.fixture(autouse=True)
def _fresh_registry():
    plugins.clear_cache()
    yield
    plugins.clear_cache()


@pytest.fixture
def broken(tmp_path, monkeypatch):
    install_fake(tmp_path / "site", monkeypatch, "broken-plugins", "0.3", BROKEN_EPS,
                 BROKEN_MODULES)


@pytest.fixture
def png(tmp_path):
    p = tmp_path / "ramp.png"
    noisy_png(p)
    return p


def test_builtins_are_in_code_and_listed_with_camnoise_as_their_package():
    for kind, want in BUILTINS.items():
        assert want <= set(plugins.names(kind))
    infos = {(i.kind, i.name): i for i in plugins.list_plugins()}
    for kind, want in BUILTINS.items():
        for name in want:
            assert infos[kind, name].package == "camnoise"
            assert infos[kind, name].value.startswith("camnoise."), infos[kind, name].value
            assert infos[kind, name].loaded, infos[kind, name].error
    assert plugins.get_estimator("liu2006") is plugins.ESTIMATORS["liu2006"]
    assert plugins.get_exporter("dng") is plugins.EXPORTERS["dng"]


def test_an_entry_point_adds_a_plugin_and_overrides_a_builtin_of_its_name(tmp_path, monkeypatch,
                                                                          png):
    install_fake(tmp_path / "site", monkeypatch, "override-plugins", "2.0", """
        [camnoise.estimators]
        liu2006 = over_mod:est
        [camnoise.readers]
        raster = over_mod:reader
        extra = over_mod:reader
    """, {"over_mod": """
        import numpy as np

        from camnoise.io import Frame
        from camnoise.nlf import NLF, bin_centers

        def est(image, *, rng=None, options=None):
            x = bin_centers()
            return NLF(x, np.full((1, x.size), 0.5), np.ones((1, x.size), bool),
                       channels=("Y",), method="override")

        class Reader:
            suffixes = (".png",)
            magic = ()
            def __call__(self, path, **options):
                return Frame(np.zeros((2, 3), np.uint8), 0.0, 1 / 255, {"format": "mine"})

        reader = Reader()
    """})
    infos = {(i.kind, i.name): i for i in plugins.list_plugins()}
    assert infos["estimator", "liu2006"].package == "override-plugins"
    assert infos["reader", "raster"].package == "override-plugins"
    assert infos["reader", "extra"].version == "2.0"
    assert infos["reader", "exr"].package == "camnoise"
    assert plugins.run_estimator("liu2006", np.zeros((4, 4))).method == "override"
    assert read_image(png).meta["format"] == "mine"


def test_a_broken_override_is_listed_and_the_builtin_stands_in(tmp_path, monkeypatch, png):
    # E.g. the entry points a stale install of camnoise itself left behind.
    install_fake(tmp_path / "site", monkeypatch, "stale", "0.0", """
        [camnoise.estimators]
        liu2006 = gone_module:liu2006
        [camnoise.readers]
        raster = gone_module:raster
    """, {})
    from camnoise.errors import CamnoiseWarning

    infos = {(i.kind, i.name): i for i in plugins.list_plugins()}
    assert infos["estimator", "liu2006"].loaded is False
    assert "gone_module" in infos["estimator", "liu2006"].error
    with pytest.warns(CamnoiseWarning, match="using camnoise's own estimator 'liu2006'"):
        assert plugins.get_estimator("liu2006") is plugins.ESTIMATORS["liu2006"]
    assert read_image(png).shape == (96, 128, 3)  # the built-in raster reader, silently


def test_a_plain_checkout_estimates_and_reads_without_install_metadata(png, tmp_path):
    # Run from the source tree with PYTHONPATH only, in a scratch directory, with
    # importlib.metadata finding no entry point at all: nothing needs install metadata.
    repo = Path(__file__).resolve().parents[2]
    code = (
        "import importlib.metadata as m, runpy, sys\n"
        "m.entry_points = lambda **kw: m.EntryPoints(())\n"
        "import camnoise\n"
        f"assert camnoise.__file__.startswith({str(repo)!r}), camnoise.__file__\n"
        f"print(camnoise.read_image({str(png)!r}).shape)\n"
        f"sys.argv = ['camnoise', 'estimate', {str(png)!r}, '--json', '--no-write']\n"
        "runpy.run_module('camnoise', run_name='__main__')\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = str(repo)
    for argv in ([sys.executable, "-c", code],
                 [sys.executable, "-m", "camnoise", "estimate", str(png), "--json",
                  "--no-write"]):
        out = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, env=env,
                             check=False)
        assert out.returncode == 0, out.stderr
        doc = json.loads(out.stdout[out.stdout.index("{"):])
        assert doc["result"]["method"].startswith("liu2006"), doc["result"]["method"]


def test_import_camnoise_reads_no_entry_points():
    code = ("import sys, importlib.metadata as m; calls = []; orig = m.entry_points; "
            "m.entry_points = lambda *a, **k: calls.append(1) or orig(*a, **k); "
            "import camnoise; camnoise.NLF; "
            "print(len(calls), 'camnoise.plugins' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["0", "False"]


def test_liu2006_through_the_plugin_equals_estimate_nlf(png):
    from camnoise.single.estimate import estimate_nlf

    img = read_image(png).array
    a = plugins.run_estimator("liu2006", img, rng=3)
    b = estimate_nlf(img, rng=3)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    doc = run_json("estimate", str(png), "--no-write", "--seed", "3")
    np.testing.assert_allclose(doc["result"]["sigma"], b.sigma, rtol=0, atol=1e-15)


def test_plugins_command_lists_broken_ones_and_the_rest(broken):
    rc, out, _err = run_cli("plugins")
    assert rc == 1
    for name in ("liu2006", "flat", "raster", "darktable", "wrongtype", "raises"):
        assert name in out
    assert "importfails" in out
    assert "broken-plugins 0.3" in out
    assert "a_dependency_that_is_not_installed" in out
    rc, out, _ = run_cli("plugins", "--kind", "estimator", "--json")
    assert rc == 1
    by = {p["name"]: p for p in json.loads(out)["plugins"]}
    assert set(by) >= {"liu2006", "flat", "importfails"}
    assert by["importfails"]["loaded"] is False
    assert by["wrongtype"]["loaded"] is True
    assert by["liu2006"]["loaded"] is True
    assert by["raises"]["package"] == "broken-plugins"
    assert by["raises"]["version"] == "0.3"


@pytest.mark.parametrize(("method", "needle"), [
    ("importfails", "failed to import: ModuleNotFoundError"),
    ("wrongtype", "returned a dict, expected an NLF"),
    ("raises", "raised ZeroDivisionError: the plugin divided by zero"),
])
def test_broken_estimator_is_one_error_line_naming_it(broken, png, method, needle):
    rc, out, err = run_cli("estimate", "--method", method, str(png), "--no-write")
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"estimator plugin '{method}' (package broken-plugins 0.3)" in lines[0]
    assert needle in lines[0]
    assert out == ""


def test_broken_plugins_do_not_break_other_commands(broken, png, tmp_path):
    # The built-in estimator, the raster reader and --method of another plugin still work.
    doc = run_json("estimate", "--method", "flat", str(png), "--no-write")
    assert doc["result"]["method"] == "flat.diff"
    assert read_image(png).shape == (96, 128, 3)
    # In a batch the plugin is loaded once, before any image: one line, not one per image.
    rc, _, err = run_cli("estimate", "--method", "importfails", str(png), str(png), "--no-write")
    assert rc == 1
    assert len(err.strip().splitlines()) == 1


def test_unknown_method_names_the_installed_ones(png):
    rc, _, err = run_cli("repeatability", "--method", "nope", str(png), str(png), "--no-write")
    assert rc == 1
    assert "no estimator plugin named 'nope'" in err
    assert "liu2006" in err


def test_method_without_posterior_and_liu_options_are_refused(broken, png):
    rc, _, err = run_cli("posterior", "--method", "flat", str(png), "--no-write")
    assert rc == 1
    assert "offers no posterior" in err
    rc, _, err = run_cli("estimate", "--method", "flat", "--components", "3", str(png),
                         "--no-write")
    assert rc == 1
    assert "--components applies to --method liu2006 only" in err


def test_repeatability_and_compare_take_method(broken, tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    img_a = noisy_png(a, seed=2)
    noisy_png(b, seed=3)
    rep = run_json("repeatability", "--method", "flat", str(a), str(b), "--threshold", "0.5",
                   "--no-write")["result"]
    assert [n["method"] for n in rep["nlfs"]] == ["flat.diff"] * 2
    assert rep["verdict"] == "consistent"
    want = plugins.run_estimator("flat", img_a)
    np.testing.assert_allclose(rep["nlfs"][0]["sigma"], want.sigma, rtol=0, atol=1e-12)
    # compare against a saved known NLF: the estimate is the plugin's.
    from camnoise.outputs import report

    ref = tmp_path / "truth.json"
    report.write_json(ref, report.make_document("estimate", want, inputs=[], command=[],
                                                method="truth"))
    rc, out, err = run_cli("compare", "--method", "flat", str(a), str(ref), "--no-write",
                           "--json")
    assert rc == 0, err
    assert "flat.diff" in out


def test_reader_returning_wrong_type_names_it(broken, tmp_path):
    p = tmp_path / "x.bad"
    p.write_bytes(b"whatever")
    with pytest.raises(plugins.PluginError, match=r"reader plugin 'badreader' \(package "
                       r"broken-plugins 0.3\) returned a list .*expected a Frame"):
        read_image(p)
    rc, _, err = run_cli("estimate", str(p), "--no-write")
    assert rc == 1
    assert len(err.strip().splitlines()) == 1
    assert "badreader" in err


def test_reader_is_chosen_by_magic_when_the_suffix_is_unknown(png, tmp_path):
    other = tmp_path / "ramp.data"
    other.write_bytes(png.read_bytes())
    np.testing.assert_array_equal(read_image(other).array, read_image(png).array)


def _stack(seed=0):
    x = bin_centers()
    rng = np.random.default_rng(seed)
    S, O = np.array([2e-4, 1.5e-4, 2.5e-4]), np.array([4e-6, 3e-6, 5e-6])
    var = S[:, None] * x[None, :] + O[:, None]
    sig = np.sqrt(var * rng.chisquare(4000, var.shape) / 4000)
    count = np.full(sig.shape, 4000)
    valid = np.zeros(sig.shape, bool)
    valid[:, 8:240] = True
    return StackNLF(x, sig, 0.95 * sig, 1.05 * sig, count, valid, channels=("R", "G", "B"),
                    n_frames=16, meta={"bin_mean": np.tile(x, (3, 1)).tolist()})


def test_export_format_darktable_and_dng_equal_the_profile_module(tmp_path):
    from camnoise.outputs import profile, report

    st = _stack()
    src = tmp_path / "cam.stack.json"
    report.write_json(src, report.make_document("stack", st, inputs=[], command=[],
                                                method="stack"))
    rc, _, err = run_cli("export", str(src), "--format", "darktable", "--maker", "Acme",
                         "--model", "X1", "--iso", "400", "-o", str(tmp_path / "dt.json"))
    assert rc == 0, err
    ref = profile.stack_profile(st, maker="Acme", model="X1", iso=400.0)
    assert json.loads((tmp_path / "dt.json").read_text()) == json.loads(
        json.dumps(ref.darktable_document()))
    rc, _, err = run_cli("export", str(src), "--format", "dng")
    assert rc == 0, err
    got = json.loads((tmp_path / "cam.stack.dng.json").read_text())
    assert got["profiles"][0]["values"] == pytest.approx(
        profile.stack_profile(st).dng[None].tag_values(), abs=0)
    # A stack's darktable export needs the camera; the input is never overwritten.
    rc, _, err = run_cli("export", str(src), "--format", "darktable", "-o",
                         str(tmp_path / "x.json"))
    assert rc == 1
    assert "needs maker, model, iso" in err
    rc, _, err = run_cli("export", str(src), "--format", "dng", "-o", str(src))
    assert rc == 1
    assert json.loads(src.read_text())["kind"] == "stack"


def test_exporter_refuses_a_kind_it_does_not_declare_and_names_a_raising_one(broken, tmp_path):
    from camnoise.nlf import NLF

    x = bin_centers()
    nlf = NLF(x, np.full((1, x.size), 0.01), np.ones((1, x.size), bool), channels=("Y",))
    with pytest.raises(plugins.PluginError, match="takes StackNLF, profile, got a NLF"):
        plugins.run_exporter("darktable", nlf, tmp_path / "o.json")
    with pytest.raises(plugins.PluginError,
                       match=r"exporter plugin 'badexport' \(package broken-plugins 0.3\) "
                             r"raised RuntimeError: exporter bug"):
        plugins.run_exporter("badexport", _stack(), tmp_path / "o.txt")


def test_newer_plugin_api_is_refused(tmp_path, monkeypatch):
    install_fake(tmp_path / "site", monkeypatch, "future-plugin", "9.0",
                 "[camnoise.estimators]\nfuture = future_mod:est\n",
                 {"future_mod": "class E:\n    api_version = 99\n    def __call__(self, i, *, "
                                "rng=None, options=None):\n        return None\nest = E()\n"})
    with pytest.raises(CamnoiseError, match="needs plugin API 99; this camnoise provides 1"):
        plugins.get_estimator("future")


def test_a_reader_warning_points_at_the_caller_and_stays_a_warning(broken, tmp_path):
    import warnings

    from camnoise.errors import CamnoiseWarning

    p = tmp_path / "x.warn"
    p.write_bytes(b"anything")
    with pytest.warns(CamnoiseWarning, match="dim data") as rec:
        frame = read_image(p)
    assert frame.shape == (4, 4)
    assert rec[0].filename == __file__  # as for the built-in readers' own warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error", CamnoiseWarning)
        with pytest.raises(CamnoiseWarning, match="dim data"):  # not a PluginError
            read_image(p)
