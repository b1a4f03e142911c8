"""The validation harness: ``layertm validate`` writes its report completely and its numbers are
self-consistent; the accuracy study (``scripts/accuracy_study.py``) fills and reads its Monte Carlo
cache, builds its model variants without global state and rewrites the golden file exactly."""

from __future__ import annotations

import contextlib
import io
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import tm_core
from service.cli import main
from service.commands.validate import default_suite
from service.report import (
    DEFAULT_MODELS,
    LOBE_THETAS_DEG,
    THETAS_DEG,
    StackResult,
    evaluate_stack,
    is_rough,
    lobe_l1,
    stack_class,
    summarize,
    summarize_classes,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
TINY = [
    str(EXAMPLES / "validation" / "bare_rough_gold.json"),
    str(EXAMPLES / "validation" / "thin_medium_aluminium.json"),
]


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    """One small run shared by the tests below: (output directory, stdout, stderr)."""
    out = tmp_path_factory.mktemp("report") / "new" / "dir"  # created by the command
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["validate", *TINY, "--out", str(out), "--samples", "300",
                     "--brdf-samples", "30", "--seed", "3", "--quiet"])
    assert code == 0, stderr.getvalue()
    return out, stdout.getvalue(), stderr.getvalue()


@pytest.mark.slow
def test_report_files_are_written(tiny_report):
    tiny_report = tiny_report[0]
    names = {p.name for p in tiny_report.iterdir()}
    assert names == {
        "report.md", "results.json", "bare_rough_gold.png", "thin_medium_aluminium.png",
        "fig1.png", "fig1_sigma_s.png",
    }
    for png in tiny_report.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tiny_report.glob(".*.tmp"))  # temporary files were renamed into place


@pytest.mark.slow
def test_report_numbers_are_consistent(tiny_report):
    tiny_report = tiny_report[0]
    doc = json.loads((tiny_report / "results.json").read_text())
    assert doc["meta"]["samples"] == 300 and doc["meta"]["seed"] == 3
    assert [s["name"] for s in doc["stacks"]] == ["bare_rough_gold", "thin_medium_aluminium"]
    assert doc["meta"]["models"] == ["tm6", "belcour", "tmx"]
    errs = {"tm6": [], "belcour": [], "tmx": []}
    for s in doc["stacks"]:
        assert s["theta_deg"] == list(THETAS_DEG)
        mc = np.array(s["albedo"]["mc"])
        assert mc.shape == (7, 3) and np.array(s["mc_stderr"]).shape == (7, 3)
        for model in errs:
            errs[model].append(np.abs(np.array(s["albedo"][model]) - mc).ravel())
        sl = s["slice"]
        assert len(sl["theta_o_deg"]) == 171
        for model in errs:
            assert np.array(sl["fcos"][model]).shape == (171, 3)
        assert np.array(sl["mc_fcos"]).shape == (len(sl["mc_theta_o_deg"]), 3)
    for model, e in errs.items():
        e = np.concatenate(e)
        assert doc["summary"][model]["max_abs_error"] == pytest.approx(e.max(), abs=1e-15)
        assert doc["summary"][model]["mean_abs_error"] == pytest.approx(e.mean(), abs=1e-15)
        assert doc["summary"][model]["n_values"] == 42
    for g in ("g=0.9", "g=0"):
        assert np.array(doc["fig1"][g]["albedo"]["mc"]).shape == (7, 3)
        assert np.array(doc["fig1"][g]["albedo"]["tmx"]).shape == (7, 3)
    sweep = doc["fig1_sigma_s_sweep"]
    for key in ("mc", "tm6", "belcour", "tmx"):
        assert len(sweep["g=0.9"][key]) == len(sweep["sigma_s"])
    # the markdown shows the same summary
    md = (tiny_report / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| tm6 |"))
    assert f"| {doc['summary']['tm6']['max_abs_error']:.4f} |" in row
    assert "Mean absolute error by incidence angle" in md
    assert "![Fig. 1](fig1.png)" in md and "![bare_rough_gold](bare_rough_gold.png)" in md
    assert md.count("| theta | ch | tm6 | belcour | tmx | mc +- s.e. |") == 4  # 2 stacks + 2 Fig. 1
    assert "| sigma_s | g | tm6 | belcour | tmx | mc +- s.e. |" in md


@pytest.mark.slow
def test_class_summary_matches_results_json(tiny_report):
    """Per-class numbers recomputed from the per-stack albedos of results.json."""
    out, stdout, _ = tiny_report
    doc = json.loads((out / "results.json").read_text())
    classes = doc["summary"]["classes"]
    assert [s["class"] for s in doc["stacks"]] == ["bare conductor", "uncoated media, rough base"]
    assert list(classes) == ["bare conductor", "uncoated media, rough base", "all"]
    md = (out / "report.md").read_text()
    for cls, entry in classes.items():
        stacks = [s for s in doc["stacks"] if cls == "all" or s["class"] == cls]
        assert entry["stacks"] == [s["name"] for s in stacks]
        for model in DEFAULT_MODELS:
            mc = [np.array(s["albedo"]["mc"]) for s in stacks]
            e = np.concatenate([np.abs(np.array(s["albedo"][model]) - m).ravel()
                                for s, m in zip(stacks, mc, strict=True)])
            se = np.concatenate([np.array(s["mc_stderr"]).ravel() for s in stacks])
            assert entry[model]["mean_abs_error"] == pytest.approx(e.mean(), abs=1e-15)
            assert entry[model]["max_abs_error"] == pytest.approx(e.max(), abs=1e-15)
            assert entry[model]["within_3_stderr"] == int(np.sum(e <= 3 * se))
            assert entry[model]["n_values"] == e.size
            cell = f"{e.mean():.4f} / {e.max():.4f}"
            assert cell in next(line for line in md.splitlines()
                                if line.startswith((f"| {cls} |", f"| **{cls}**")))
            assert f"{model} {cell} ({int(np.sum(e <= 3 * se))}/{e.size})" in stdout
    assert classes["all"]["tm6"]["mean_abs_error"] == doc["summary"]["tm6"]["mean_abs_error"]


@pytest.mark.slow
def test_lobe_metric_matches_results_json(tiny_report):
    """Both tiny stacks are rough: theta_i = 60 slices exist and the L1 numbers recompute."""
    out, stdout, _ = tiny_report
    doc = json.loads((out / "results.json").read_text())
    lobes = doc["summary"]["lobes"]
    assert lobes["stacks"] == ["bare_rough_gold", "thin_medium_aluminium"]
    assert lobes["theta_i_deg"] == list(LOBE_THETAS_DEG)
    for s in doc["stacks"]:
        assert s["rough"]
        for t in LOBE_THETAS_DEG:
            sl = s["slice"] if t == 30.0 else s["extra_slices"][f"theta_i={t:g}"]
            on_grid = np.isin(sl["theta_o_deg"], sl["mc_theta_o_deg"])
            mc = np.array(sl["mc_fcos"])
            for model in DEFAULT_MODELS:
                f = np.array(sl["fcos"][model])[on_grid]
                want = np.abs(f - mc).sum() / mc.sum()
                assert s["lobe_l1"][f"theta_i={t:g}"][model] == pytest.approx(want, rel=1e-12)
    for k, t in enumerate(LOBE_THETAS_DEG):
        for model in DEFAULT_MODELS:
            vals = [s["lobe_l1"][f"theta_i={t:g}"][model] for s in doc["stacks"]]
            assert lobes[model][k] == pytest.approx(np.mean(vals), rel=1e-12)
        assert f"theta_i {t:g} deg: tm6 {lobes['tm6'][k]:.3f}" in stdout
    md = (out / "report.md").read_text()
    assert "## Lobe shapes" in md and "## Per stack class" in md
    # bare rough gold is exact in tm6 and tmx: their slices coincide, so do their L1 errors
    bare = doc["stacks"][0]["lobe_l1"]["theta_i=60"]
    assert bare["tm6"] == pytest.approx(bare["tmx"], rel=1e-9)


def test_summary_of_known_errors():
    def result(name, tm6, mc):
        thetas = np.array([0.0, 60.0])
        r = StackResult(name=name, stack=None, thetas_deg=thetas)  # type: ignore[arg-type]
        r.albedo = {"tm6": np.array(tm6), "belcour": np.array(mc), "mc": np.array(mc)}
        r.mc_stderr = np.full((2, 3), 0.01)
        return r

    a = result("a", [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]], [[0.5, 0.52, 0.5], [0.5, 0.5, 0.5]])
    b = result("b", [[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]], [[0.1, 0.1, 0.1], [0.3, 0.2, 0.2]])
    s = summarize([a, b])
    assert s["tm6"]["max_abs_error"] == pytest.approx(0.1)
    assert s["tm6"]["mean_abs_error"] == pytest.approx(0.12 / 12)
    assert s["tm6"]["within_3_stderr"] == 11
    assert s["tm6"]["worst"] == {"stack": "b", "theta_deg": 60.0, "channel": "R",
                                 "abs_error": pytest.approx(0.1)}
    assert s["tm6"]["mean_abs_error_by_theta"] == pytest.approx([0.02 / 6, 0.1 / 6])
    assert s["belcour"]["max_abs_error"] == 0.0
    assert s["mc_max_stderr"] == 0.01


def _layers(*layers):
    return tm_core.Stack(layers=tuple(layers))


GOLD = {"ior": (0.18, 0.43, 1.36), "k": (3.42, 2.34, 1.77)}


def test_stack_class_follows_the_layers():
    C, D, M = tm_core.Conductor, tm_core.Dielectric, tm_core.Medium
    white = M(thickness=1.0, sigma_s=1.0, sigma_a=0.0, g=0.3)
    dark = M(thickness=1.0, sigma_s=0.5, sigma_a=(0.0, 0.1, 1.0), g=0.3)
    smooth, rough = C(**GOLD, alpha=0.0), C(**GOLD, alpha=0.2)
    mirror = C(ior=0.001, k=1000.0, alpha=0.0)
    cases = {
        "bare conductor": [_layers(rough), _layers(mirror)],
        "lossless furnace": [_layers(D(1.5, 0.3), mirror), _layers(white, mirror)],
        "two or more coats": [_layers(D(1.5, 0.0), white, D(1.8, 0.1), rough)],
        "absorbing medium, rough base": [_layers(D(1.5, 0.05), dark, rough), _layers(dark, rough)],
        "uncoated media, smooth base": [_layers(white, smooth), _layers(dark, smooth)],
        "uncoated media, rough base": [_layers(white, rough)],
        "smooth coat": [_layers(D(1.5, 0.0), smooth)],
        "smooth coat over media": [_layers(D(1.5, 0.0), dark, smooth)],
        "rough coat": [_layers(D(1.5, 0.3), rough)],
        "rough coat over media": [_layers(D(1.5, 0.3), white, smooth)],
    }
    for want, stacks in cases.items():
        for st in stacks:
            assert stack_class(st) == want, st
    assert is_rough(_layers(D(1.5, 0.3), white, rough))
    assert not is_rough(_layers(D(1.5, 0.0), rough)) and not is_rough(_layers(white, smooth))


def test_lobe_l1_of_known_slices():
    mc = np.array([[1.0, 2.0], [3.0, 4.0]])
    se = np.full((2, 2), 0.1)
    l1, noise = lobe_l1(mc + np.array([[0.5, -0.5], [0.0, 1.0]]), mc, se)
    assert l1 == pytest.approx(2.0 / 10.0)
    assert noise == pytest.approx(np.sqrt(2 / np.pi) * 0.4 / 10.0)
    assert lobe_l1(mc, mc, se)[0] == 0.0


def test_summary_per_class_groups_by_layers():
    def result(name, stack, err):
        r = StackResult(name=name, stack=stack, thetas_deg=np.array([0.0]), models=("tmx",))
        r.albedo = {"tmx": np.full((1, 3), 0.5 + err), "mc": np.full((1, 3), 0.5)}
        r.mc_stderr = np.full((1, 3), 0.01)
        return r

    rough = tm_core.Conductor(**GOLD, alpha=0.2)
    coat = tm_core.Dielectric(1.5, 0.3)
    rs = [result("a", _layers(rough), 0.0), result("b", _layers(coat, rough), 0.1),
          result("c", _layers(rough), 0.05)]
    s = summarize_classes(rs, ("tmx",))
    assert list(s) == ["bare conductor", "rough coat", "all"]
    assert s["bare conductor"]["stacks"] == ["a", "c"]
    assert s["bare conductor"]["tmx"] == {"mean_abs_error": pytest.approx(0.025),
                                          "max_abs_error": pytest.approx(0.05),
                                          "n_values": 6, "within_3_stderr": 3}
    assert s["all"]["tmx"]["mean_abs_error"] == pytest.approx(0.15 / 3)
    assert s["rough coat"]["tmx"]["within_3_stderr"] == 0


def test_models_option_chooses_the_models(tmp_path, capsys):
    st = tm_core.Stack(layers=(tm_core.Conductor(**GOLD, alpha=0.2),))
    r = evaluate_stack("x", st, samples=50, brdf_samples=1, seed=0, slices=False, models=("tmx",))
    assert set(r.albedo) == {"tmx", "mc"} and r.models == ("tmx",)
    out = tmp_path / "o"
    assert main(["validate", TINY[0], "--out", str(out), "--models", "tm6,mc"]) == 2
    assert "unknown model 'mc'" in capsys.readouterr().err and not out.exists()


def test_bad_stack_is_reported_and_nothing_is_written(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"layers": [{"type": "medium", "thickness": 1, "sigma_s": 1, "g": 1}, '
                   '{"type": "conductor", "material": "gold"}]}')
    out = tmp_path / "out"
    assert main(["validate", TINY[0], str(bad), "--out", str(out), "--samples", "10"]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == "" and err == f"layertm: error: {bad}: layers[0].g: must be in (-1, 1)\n"
    assert not out.exists()


def test_diffuse_base_cannot_be_validated(tmp_path, capsys):
    lambert = tmp_path / "lambert.json"
    lambert.write_text(
        '{"layers": [{"type": "dielectric", "ior": 1.5}, {"type": "diffuse", "albedo": 0.5}]}'
    )
    assert main(["validate", str(lambert), "--out", str(tmp_path / "o"), "--samples", "10"]) == 2
    assert capsys.readouterr().err == (
        f"layertm: error: {lambert}: a diffuse base cannot be validated (tm6 does not support it)\n"
    )


def test_out_must_be_a_directory(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("")
    assert main(["validate", TINY[0], "--out", str(target), "--samples", "10"]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err


def test_default_suite_is_the_validation_directory():
    suite = default_suite()
    assert len(suite) >= 10 and all(p.parent.name == "validation" for p in suite)


@pytest.mark.slow
def test_printed_summary_matches_the_report(tiny_report):
    out, stdout, stderr = tiny_report
    assert stderr == ""  # --quiet: no progress bar
    doc = json.loads((out / "results.json").read_text())
    assert stdout.splitlines()[0] == "validation of 2 stacks against mc (300 walks per angle):"
    for model in ("tm6", "belcour", "tmx"):
        m = re.search(rf"{model}\s+max abs albedo error (\d\.\d{{4}}), mean (\d\.\d{{4}})", stdout)
        assert m, stdout
        assert float(m.group(1)) == pytest.approx(doc["summary"][model]["max_abs_error"], abs=5e-5)
        assert float(m.group(2)) == pytest.approx(doc["summary"][model]["mean_abs_error"], abs=5e-5)
    assert stdout.rstrip().endswith(" s CPU)") and str(out / "report.md") in stdout


# --------------------------------------------------------------------------- the accuracy study

GOLDEN = Path(__file__).resolve().parents[1] / "tm_core" / "data" / "tmx_golden.json"
TINY_STUDY = ["--random", "1", "--samples", "50", "--lobe-samples", "4", "--worst", "0"]


def _study_script():
    from scripts import accuracy_study

    return accuracy_study


def test_golden_writer_reproduces_the_golden_file(tmp_path):
    """A cache holding the golden file's values gives back the golden file, byte for byte: the
    stacks, their order, the seeds and the cache keys of the study are those it was made with."""
    from service.validation.reference import McCache
    from service.validation.study import StudyConfig, study_stacks

    config = StudyConfig(cache_dir=tmp_path)
    gold = json.loads(GOLDEN.read_text())
    cache = McCache(config.albedo_cache)
    suite = [s for s in study_stacks(config) if s.source == "suite"]
    assert [s.name for s in suite] == list(gold["stacks"])
    for s in suite:
        ref = gold["stacks"][s.name]
        cache.put(config.albedo_key(s), {"value": ref["value"], "stderr": ref["stderr"]})
    out = tmp_path / "golden.json"
    assert _study_script().main(["--cache", str(tmp_path), "--golden", str(out)]) == 0
    assert out.read_text() == GOLDEN.read_text()


@pytest.mark.slow
def test_study_commands_of_the_readme_give_finite_lobe_errors(tmp_path, capsys):
    """``--mc-only`` then ``--lobes --reciprocity`` (the README's two steps): the first fills
    the lobe cache too, and a run whose lobe cache is missing computes it first; the lobe means
    are finite either way (they were NaN with NumPy warnings when the first step skipped the
    slices)."""
    study_script = _study_script()
    cache = ["--cache", str(tmp_path), *TINY_STUDY]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert study_script.main(["--mc-only", *cache]) == 0
        assert "14 mc albedo jobs" in capsys.readouterr().out
        assert len(json.loads((tmp_path / "mc_lobe_cache.json").read_text())) == 16
        assert study_script.main(["--lobes", "--reciprocity", *cache]) == 0
        out = capsys.readouterr().out
        assert "0 mc albedo jobs" in out and "0 mc lobe jobs" in out
        first = json.loads((tmp_path / "study.json").read_text())
        (tmp_path / "mc_lobe_cache.json").unlink()
        assert study_script.main(["--lobes", *cache]) == 0
        assert "16 mc lobe jobs" in capsys.readouterr().out
    doc = json.loads((tmp_path / "study.json").read_text())
    assert len(doc["lobes"]) == 16  # 8 rough suite stacks x 2 angles
    assert doc["lobes_mean"] == first["lobes_mean"]  # the same seeds: the same references
    assert all(np.isfinite(v) for v in doc["lobes_mean"].values())
    assert set(first["reciprocity"]) == {"tm6", "tmx"}
    assert len(doc["rows"]) == 14 and doc["summary"]["ALL"]["n_stacks"] == 14


def test_model_variants_are_callables_and_change_nothing_global():
    from service.validation.study import model_variants
    from tm_core.api import MODELS
    from tm_core.models import tmx

    registered = list(MODELS)
    plain = model_variants(["tm6", "tmx"])
    assert plain == {"tm6": "tm6", "tmx": "tmx"}
    ablated = model_variants(["tmx", "tmx-classes"], ablate=["trap"])
    assert ablated["tmx"].keywords == {"features": tmx.Features(trap=False)}
    assert ablated["tmx-classes"].func is tmx.class_lobes
    assert list(MODELS) == registered and tmx.Features().trap
    st = tm_core.Stack(layers=(tm_core.Dielectric(1.5, 0.0), tm_core.Conductor(**GOLD, alpha=0.0)))
    mu = np.array([0.3])
    # the switch reaches the model: without the trapped class, light reflected back under the
    # smooth coat goes to another lobe (the energies, from the ordinates, stay)
    off, on = tm_core.lobes(st, mu, model=ablated["tmx"]), tm_core.lobes(st, mu)
    assert not np.allclose(off.alpha, on.alpha)
    np.testing.assert_allclose(off.energy.sum(axis=-2), on.energy.sum(axis=-2), rtol=1e-12)
    with pytest.raises(ValueError, match="unknown feature 'nope'"):
        model_variants(["tmx"], ablate=["nope"])
    with pytest.raises(ValueError, match="unknown model 'mc'"):
        model_variants(["mc"])


def test_mc_cache_round_trip_and_keys(tmp_path):
    from service.validation.reference import McCache, cache_key

    st = tm_core.Stack(layers=(tm_core.Conductor(**GOLD, alpha=0.2),))
    k1, k2 = cache_key(st, "a"), cache_key(st, "b")
    assert k1 != k2 and len(k1) == 40
    cache = McCache(tmp_path / "sub" / "c.json")
    assert len(cache) == 0 and cache.get(k1) is None
    cache.put(k1, {"value": [1.0], "stderr": [0.1]})
    assert k1 in McCache(tmp_path / "sub" / "c.json") and not list(tmp_path.glob("sub/*.tmp"))
