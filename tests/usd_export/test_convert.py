"""convert(): every format end to end, provenance, names, determinism; the `layertm convert` CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

import tm_core
import usd_export
from tm_core import Conductor, Dielectric, Medium, Stack
from usd_export import materialx
from usd_export.material import written_nodes
from usd_export.testing import usd_material_to_mtlx

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.json"))

GOLD = Stack((Dielectric(1.5, 0.05), Medium(0.5, 0.3, (0.05, 0.1, 0.3), 0.5),
              Conductor((0.2, 0.5, 1.3), (3.4, 2.2, 1.9), 0.2)), name="coated gold!")


def _read_mtlx(data: bytes):
    """The MaterialX document in ``.mtlx`` bytes."""
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlString(doc, data.decode())
    return doc


def _reopen(data: bytes, fmt: str, tmp_path: Path, stem: str = "x") -> Usd.Stage:
    p = tmp_path / f"{stem}.{fmt}"
    p.write_bytes(data)
    return Usd.Stage.Open(str(p))


def _needs(network) -> str:
    """The oldest MaterialX line a network's inputs need, read off what is written."""
    names = {i for _, i, _, _ in usd_export.node_inputs(network)}
    return "1.39.5" if "retroreflective" in names else "1.39" if "color82" in names else "1.38"


@pytest.mark.parametrize("fmt", usd_export.FORMATS)
def test_convert_every_format_reopens_with_provenance(fmt, synthetic_model, tmp_path):
    stacks = [GOLD, Stack((Conductor(0.2, 3.0, 0.3),), name="coated gold!")]
    res = usd_export.convert(stacks, fmt, model=synthetic_model, materialx="1.39.5")
    assert res.fmt == fmt and res.media_type == usd_export.MEDIA_TYPES[fmt]
    names = [m.name for m in res.materials]
    assert names == ["coated_gold", "coated_gold_2"]
    for m in res.materials:
        assert 1 <= len(m.lobes) <= 8
        # a 1.39 document: 1.39 at least, 1.39.5 with a retroreflective lobe
        assert m.min_materialx == max("1.39", _needs(m.network))
        assert np.isfinite(list(m.errors.to_dict().values())).all()
    if fmt == "mtlx":
        doc = _read_mtlx(res.data)
        assert doc.getVersionString() == "1.39"
        assert materialx.validate(doc) == (True, "")
        prov = json.loads(doc.getNode("coated_gold").getDocString())
    else:
        stage = _reopen(res.data, fmt, tmp_path)
        mat = stage.GetPrimAtPath("/World/Looks/coated_gold")
        assert mat.GetAttribute("config:mtlx:version").Get() == "1.39"
        nodes, _ = written_nodes(res.materials[0].network)
        assert [p.GetName() for p in mat.GetChild("Lobes").GetChildren()] == \
            [n.name for n in nodes]
        prov = {k: mat.GetCustomDataByKey(f"layertm:{k}") for k in
                ("sourceStack", "layertmVersion", "model", "materialx", "minMaterialXVersion",
                 "lobeCount")}
        prov["fit"] = {k: mat.GetCustomDataByKey(f"layertm:fit:{k}") for k in
                       ("albedoRmsError", "albedoMaxError", "brdfRelL2Error")}
    assert prov["model"] == "synthetic" and prov["materialx"] == "1.39.5"
    assert prov["minMaterialXVersion"] == res.materials[0].min_materialx
    assert prov["layertmVersion"] == usd_export.layertm_version()
    assert prov["fit"]["albedoMaxError"] == res.materials[0].errors.albedo_max
    # the source stack round-trips through the stack-file schema
    from service.schema import parse_stack

    back = parse_stack(prov["sourceStack"])
    assert back.name == GOLD.name and back.ambient_ior == GOLD.ambient_ior
    for x, y in zip(back.layers, GOLD.layers, strict=True):   # same physics (the schema makes
        assert type(x) is type(y)                              # single numbers RGB triples)
        for field in x.__dataclass_fields__:
            np.testing.assert_array_equal(np.broadcast_to(getattr(x, field), (3,)),
                                          np.broadcast_to(getattr(y, field), (3,)))


@pytest.mark.parametrize("fmt", usd_export.FORMATS)
def test_the_default_is_the_portable_materialx(fmt, tmp_path):
    """Default output: a 1.38 document (loads in 1.38.10 and every 1.39.x; the releases
    themselves: test_materialx_versions.py), its provenance and report saying so."""
    from service.schema import parse_stack

    stack = parse_stack((ROOT / "examples" / "coated_gold.json").read_bytes())
    res = usd_export.convert([stack], fmt)
    (m,) = res.materials
    assert usd_export.DEFAULT_MATERIALX == "1.38" and m.min_materialx == "1.38"
    assert m.to_dict()["minMaterialXVersion"] == "1.38"
    if fmt == "mtlx":
        assert b'<materialx version="1.38">' in res.data
        prov = json.loads(_read_mtlx(res.data).getNode(m.name).getDocString())
        assert prov["materialx"] == "1.38" and prov["minMaterialXVersion"] == "1.38"
    else:
        stage = _reopen(res.data, fmt, tmp_path)
        mat = stage.GetPrimAtPath(f"/World/Looks/{m.name}")
        assert mat.GetAttribute("config:mtlx:version").Get() == "1.38"
        assert mat.GetCustomDataByKey("layertm:minMaterialXVersion") == "1.38"
    for bad in ("1.39.4", "2", ""):
        with pytest.raises(ValueError, match=r"materialx: must be one of 1\.38, 1\.39, 1\.39\.5"):
            usd_export.convert([stack], fmt, materialx=bad)


@pytest.mark.parametrize("fmt", usd_export.FORMATS)
def test_same_input_same_bytes(fmt, synthetic_model):
    a = usd_export.convert([GOLD], fmt, model=synthetic_model).data
    b = usd_export.convert([GOLD], fmt, model=synthetic_model).data
    assert a == b


def test_max_lobes_no_sphere_and_argument_errors(synthetic_model, tmp_path):
    res = usd_export.convert([GOLD], "usda", max_lobes=1, sphere=False, model=synthetic_model)
    assert len(res.materials[0].lobes) == 1
    stage = _reopen(res.data, "usda", tmp_path)
    assert not stage.GetPrimAtPath("/World/Sphere")
    one = res.materials[0].errors
    full = usd_export.convert([GOLD], "usda", model=synthetic_model).materials[0].errors
    assert full.brdf_rel_l1 < one.brdf_rel_l1   # more lobes, better shape
    for kwargs, match in [({"fmt": "obj"}, "fmt"), ({"fmt": "usda", "max_lobes": 0}, "max_lobes"),
                          ({"fmt": "usda", "names": ["a", "b"]}, "names")]:
        with pytest.raises(ValueError, match=match):
            usd_export.convert([GOLD], model=synthetic_model, **kwargs)
    with pytest.raises(ValueError, match="stacks"):
        usd_export.convert([], "usda")
    with pytest.raises(ValueError, match="balance"):
        usd_export.convert([GOLD], "usda", balance=-1.0, model=synthetic_model)
    with pytest.raises(ValueError, match="format"):
        usd_export.format_from_path("x.usdz")
    assert usd_export.format_from_path("A.USDC") == "usdc"


def test_fit_stack_checks_max_lobes():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="max_lobes"):
            usd_export.fit_stack(GOLD, max_lobes=bad)


@pytest.mark.parametrize("fmt", usd_export.FORMATS)
def test_one_lobe_export_is_valid_and_as_energy_correct_as_one_lobe_allows(fmt, tmp_path):
    """``max_lobes = 1`` on a coated metal (examples/coated_gold, default model tmx).

    All model lobes merge into one target (the model's total albedo) and one
    generalized_schlick lobe is fitted to it; the view scale (usd_export.view) then brings the
    albedo to the model's. Measured against tmx: albedo RMS 0.0003, max 0.0013 (the lobe alone:
    0.138, the coat's Fresnel rise at grazing, which one lobe, its colours fitted to look the
    same under MaterialX's environment lighting (nearly flat), cannot follow together with the
    base; 0.098 before that), BRDF relative L1 0.315: one lobe has the albedo but not the shape
    (default 8 lobes: 0.040). Bounds with ~25 % margin. The file is a valid MaterialX network of
    one lobe.
    """
    from service.schema import parse_stack

    stack = parse_stack((ROOT / "examples" / "coated_gold.json").read_bytes())
    res = usd_export.convert([stack], fmt, max_lobes=1)
    (m,) = res.materials
    assert len(m.lobes) == 1 and m.n_model_lobes > 1
    e = m.errors
    assert e.albedo_rms <= 0.0014 and e.albedo_max <= 0.0039 and e.brdf_rel_l1 <= 0.39, e
    assert 0.09 <= e.lobe_max <= 0.17   # the lobe before the scale: its target is the total
    if fmt == "mtlx":
        doc = _read_mtlx(res.data)
        assert materialx.validate(doc) == (True, "")
    else:
        stage = _reopen(res.data, fmt, tmp_path, stem=f"one_{fmt}")
        doc = usd_material_to_mtlx(stage.GetPrimAtPath(f"/World/Looks/{m.name}"))
        ok, msg = doc.validate()
        assert ok, msg


def _nan_model(what: str):
    """The synthetic model with a NaN roughness or energy in its forward lobe (lobe 2)."""
    from usd_export.testing import synthetic_lobes

    def model(stack: Stack, cos_theta_i: np.ndarray) -> tm_core.Lobes:
        lobes = synthetic_lobes(stack, cos_theta_i)
        if what == "roughness":
            lobes.alpha[..., 2] = np.nan
        else:
            lobes.energy[..., 2, :] = np.nan
        return lobes

    return model


@pytest.mark.parametrize("what", ["roughness", "energy"])
def test_non_finite_model_lobes_are_refused_before_the_fit(what):
    # A model that returns a NaN roughness used to surface as an AssertionError in the merge
    # for max_lobes = 1 (no pair left to merge) and as a NaN bin index for more lobes; a NaN
    # energy was dropped silently and left NaN fit errors. Both are refused with the lobe named.
    with tm_core.api.MODELS.registered("nan_model", _nan_model(what)) as name:
        for n in (1, 2, 8):
            with pytest.raises(FloatingPointError, match=f"lobe 2 .*non-finite {what}"):
                usd_export.convert([GOLD], "usda", max_lobes=n, model=name)


# --------------------------------------------------------------------------- the default model

def _provenance_model(data: bytes, fmt: str, tmp_path: Path, name: str) -> str:
    if fmt == "mtlx":
        return json.loads(_read_mtlx(data).getNode(name).getDocString())["model"]
    stage = _reopen(data, fmt, tmp_path, stem=f"prov_{fmt}")
    return stage.GetPrimAtPath(f"/World/Looks/{name}").GetCustomDataByKey("layertm:model")


@pytest.mark.parametrize("fmt", usd_export.FORMATS)
def test_convert_defaults_to_tmx_and_records_the_model(fmt, tmp_path):
    from tm_core.api import DEFAULT_MODEL

    assert DEFAULT_MODEL == "tmx"
    stack = Stack((Dielectric(1.5, 0.2), Conductor((0.2, 0.5, 1.3), (3.4, 2.2, 1.9), 0.1)),
                  name="coat")
    default = usd_export.convert([stack], fmt)
    assert [m.model for m in default.materials] == ["tmx"]
    assert _provenance_model(default.data, fmt, tmp_path, "coat") == "tmx"
    assert default.data == usd_export.convert([stack], fmt, model="tmx").data
    tm6 = usd_export.convert([stack], fmt, model="tm6")
    assert [m.model for m in tm6.materials] == ["tm6"]
    assert _provenance_model(tm6.data, fmt, tmp_path, "coat") == "tm6"
    # tm6's own numbers: the fit of tm6's lobes, not tmx's
    assert tm6.materials[0].errors == usd_export.fit_stack(stack, model="tm6").errors
    assert tm6.materials[0].errors != default.materials[0].errors


def test_cli_convert_defaults_to_tmx_and_model_tm6_still_works(tmp_path, capsys):
    from service.schema import parse_stack

    stack = parse_stack(EXAMPLES[0].read_bytes())
    runs = {}
    for argv in ([], ["--model", "tm6"], ["--model", "belcour"]):
        out = tmp_path / f"x{len(runs)}.usda"
        code, stdout, err = _cli(["convert", str(EXAMPLES[0]), "-o", str(out), "--json", *argv],
                                 capsys)
        assert code == 0, err
        model = argv[1] if argv else "tmx"
        rep = json.loads(stdout)["materials"][0]
        assert rep["model"] == model
        assert _provenance_model(out.read_bytes(), "usda", tmp_path, rep["name"]) == model
        assert rep["fit"] == usd_export.fit_stack(stack, model=model).errors.to_dict()
        runs[model] = rep["fit"]
    assert runs["tmx"] != runs["tm6"]
    code, stdout, _ = _cli(["convert", str(EXAMPLES[0]), "-o", str(tmp_path / "y.usda")], capsys)
    assert code == 0 and stdout.rstrip().endswith("model tmx)")


# --------------------------------------------------------------------------- the CLI


def _cli(argv, capsys):
    from service.cli import main

    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_converts_several_stacks_into_a_library(tmp_path, capsys):
    out = tmp_path / "lib.usda"
    a, b = EXAMPLES[0], EXAMPLES[1]
    code, stdout, err = _cli(["convert", str(a), str(b), "-o", str(out)], capsys)
    assert code == 0, err
    assert "albedo max" in stdout and f"wrote {out}" in stdout
    stage = Usd.Stage.Open(str(out))
    looks = [p.GetName() for p in stage.GetPrimAtPath("/World/Looks").GetChildren()]
    assert len(looks) == 2 and all(stage.GetPrimAtPath(f"/World/Spheres/{n}") for n in looks)
    first = out.read_bytes()
    code, _, _ = _cli(["convert", str(a), str(b), "-o", str(out)], capsys)
    assert code == 0 and out.read_bytes() == first
    code, stdout, _ = _cli(["convert", str(a), "-o", str(tmp_path / "x.mtlx"), "--json",
                            "--max-lobes", "2"], capsys)
    rep = json.loads(stdout)
    assert code == 0 and rep["format"] == "mtlx" and len(rep["materials"][0]["lobes"]) <= 2
    assert sorted(os.listdir(tmp_path)) == ["lib.usda", "x.mtlx"]


@pytest.mark.parametrize(("argv", "message"), [
    (["convert", "{a}", "-o", "{tmp}/x.obj"], "unknown format"),
    (["convert", "{tmp}/missing.json", "-o", "{tmp}/x.usda"], "no such file"),
    (["convert", "{a}", "-o", "{tmp}/no/dir/x.usda"], "cannot write"),
    (["convert", "{a}", "-o", "{tmp}/x.usda", "--max-lobes", "0"], "positive integer"),
])
def test_cli_errors_go_to_stderr_with_exit_2(argv, message, tmp_path, capsys):
    argv = [s.format(a=EXAMPLES[0], tmp=tmp_path) for s in argv]
    try:
        code, _, err = _cli(argv, capsys)
    except SystemExit as e:  # argparse errors
        code, err = e.code, capsys.readouterr().err
    assert code == 2 and message in err
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_cli_balance_option_reaches_the_fit(tmp_path, capsys):
    """--balance is the fit's joint colour balance: each run reports exactly the fit of that
    balance (what the balance does to the errors is the fit's, tests/usd_export/test_fit.py)."""
    from service.schema import parse_stack

    stack = parse_stack(EXAMPLES[0].read_bytes())
    runs = {}
    for lam in ("0", "0.05"):
        code, out, _ = _cli(["convert", str(EXAMPLES[0]), "-o", str(tmp_path / f"{lam}.usda"),
                             "--json", "--balance", lam], capsys)
        assert code == 0
        runs[lam] = json.loads(out)["materials"][0]["fit"]
        assert runs[lam] == usd_export.fit_stack(stack, balance=float(lam)).errors.to_dict()
    assert runs["0"] != runs["0.05"]
    try:
        code, _, err = _cli(["convert", str(EXAMPLES[0]), "-o", str(tmp_path / "x.usda"),
                             "--balance", "-1"], capsys)
    except SystemExit as e:  # older service.cli let argparse exit
        code, err = e.code, capsys.readouterr().err
    assert code == 2 and "--balance" in err


def test_cli_interrupt_mid_write_leaves_previous_file(tmp_path, capsys, monkeypatch):
    out = tmp_path / "x.usdc"
    out.write_bytes(b"previous")

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(usd_export.io.os, "replace", interrupted)
    code, _, err = _cli(["convert", str(EXAMPLES[0]), "-o", str(out)], capsys)
    assert code == 130 and "interrupted" in err
    assert out.read_bytes() == b"previous" and sorted(os.listdir(tmp_path)) == ["x.usdc"]


# --------------------------------------------------------------------------- the example stacks

#: The example fits are measured for the default model (tmx) and for ``model="tm6"``, which
#: must still give tm6's own numbers.
FIT_MODELS = ("tmx", "tm6")


@pytest.fixture(scope="module")
def example_fits():
    from service.schema import parse_stack

    stacks = {p.stem: parse_stack(p.read_bytes()) for p in EXAMPLES}
    fits = {("tmx", n): usd_export.fit_stack(s) for n, s in stacks.items()}  # the default model
    fits |= {("tm6", n): usd_export.fit_stack(s, model="tm6") for n, s in stacks.items()}
    return fits


def test_examples_fit_errors_are_finite_and_albedo_conserves(example_fits):
    assert len(example_fits) == len(FIT_MODELS) * len(EXAMPLES) >= 10
    for (model, name), f in example_fits.items():
        assert f.model == model, name   # the default is tmx; tm6 on request
        assert np.all(np.isfinite(f.albedo_export)), name
        assert f.albedo_export.max() <= 1.0 + 1e-6, name
        assert 1 <= len(f.lobes) <= 8
        # the stored fit errors are the NumPy evaluator's albedo of the written parameters
        from usd_export import network

        mu = np.cos(np.radians(f.theta_deg))
        np.testing.assert_allclose(network.albedo(f.network, mu)[:, :f.albedo_model.shape[-1]],
                                   f.albedo_export, atol=1e-9)
        # ... against the albedo of the model named
        np.testing.assert_allclose(f.albedo_model, tm_core.albedo(_stack(name), mu, model=model),
                                   rtol=1e-12)


def _stack(name: str) -> Stack:
    from service.schema import parse_stack

    return parse_stack((ROOT / "examples" / f"{name}.json").read_bytes())
