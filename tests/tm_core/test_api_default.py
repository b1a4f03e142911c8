"""tm_core.api: ``DEFAULT_MODEL`` is tmx for every entry point; ``model="tm6"`` is still tm6;
``MODELS`` is a read-only, lazily imported registry of callables, and a callable is a model."""

from __future__ import annotations

import functools
import subprocess
import sys

import numpy as np
import pytest

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack
from tm_core.api import DEFAULT_MODEL, MODELS
from tm_core.models import tm6, tmx

STACK = Stack(
    (
        Dielectric(1.5, 0.2),
        Medium(0.5, (1.0, 0.5, 0.2), (0.02, 0.05, 0.1), 0.6),
        Conductor((0.18, 0.54, 1.36), (3.42, 2.23, 1.86), 0.1),
    ),
    name="coated_dusty_gold",
)
WI = np.array([[0.5, 0.0, np.sqrt(0.75)], [0.0, 0.0, 1.0], [0.9, 0.1, np.sqrt(1 - 0.82)]])
WO = np.array([[-0.5, 0.0, np.sqrt(0.75)], [0.3, 0.4, np.sqrt(0.75)], [-0.2, 0.6, np.sqrt(0.6)]])
U = np.random.default_rng(3).random((3, 3))


def test_default_model_is_tmx_and_a_known_model():
    assert DEFAULT_MODEL == "tmx"
    assert DEFAULT_MODEL in MODELS and "tm6" in MODELS and "belcour" in MODELS


def test_lobes_default_is_the_tmx_module_and_tm6_the_tm6_module():
    mu = np.array([1.0, 0.5, 0.1])
    d, x, s = tm_core.lobes(STACK, mu), tmx.stack_to_lobes(STACK, mu), tm6.stack_to_lobes(STACK, mu)
    np.testing.assert_array_equal(d.energy, x.energy)
    np.testing.assert_array_equal(d.alpha, x.alpha)
    t = tm_core.lobes(STACK, mu, model="tm6")
    np.testing.assert_array_equal(t.energy, s.energy)
    np.testing.assert_array_equal(t.alpha, s.alpha)


@pytest.mark.parametrize(
    ("name", "args"),
    [
        ("albedo", (np.array([1.0, 0.5, 0.1]),)),
        ("brdf", (WI, WO)),
        ("pdf", (WI, WO)),
    ],
)
def test_evaluations_default_to_tmx_and_tm6_differs(name, args):
    fn = getattr(tm_core, name)
    default = fn(STACK, *args)
    np.testing.assert_array_equal(default, fn(STACK, *args, model="tmx"))
    other = fn(STACK, *args, model="tm6")
    assert np.abs(default - other).max() > 1e-3  # the two models are told apart here


def test_sample_defaults_to_tmx():
    d, x = tm_core.sample(STACK, WI, U), tm_core.sample(STACK, WI, U, model="tmx")
    np.testing.assert_array_equal(d.wo, x.wo)
    np.testing.assert_array_equal(d.weight, x.weight)
    t = tm_core.sample(STACK, WI, U, model="tm6")
    assert np.abs(t.weight - d.weight).max() > 1e-3


def test_models_is_a_read_only_registry_of_callables_in_order():
    assert list(MODELS) == ["tmx", "tm6", "belcour"]
    assert MODELS["tmx"] is tmx.stack_to_lobes and MODELS["tm6"] is tm6.stack_to_lobes
    assert tm_core.MODELS is MODELS
    with pytest.raises(TypeError):
        MODELS["x"] = tmx.stack_to_lobes  # type: ignore[index]  # the point: no item assignment


def test_import_tm_core_imports_no_model():
    code = ("import sys, tm_core; assert 'tmx' in tm_core.MODELS; "
            "print(sorted(m for m in sys.modules if m.startswith('tm_core.models')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_callable_is_a_model():
    mu = np.array([1.0, 0.5, 0.1])
    variant = functools.partial(tmx.stack_to_lobes, features=tmx.Features())
    np.testing.assert_array_equal(tm_core.albedo(STACK, mu, model=variant),
                                  tm_core.albedo(STACK, mu))
    np.testing.assert_array_equal(tm_core.albedo(STACK, mu, model=tm6.stack_to_lobes),
                                  tm_core.albedo(STACK, mu, model="tm6"))


def test_unknown_model_names_the_known_ones():
    known = (r"model: must be one of \['belcour', 'tm6', 'tmx'\]"
             r" \(or, for brdf and albedo, angular\), got 'x'")
    with pytest.raises(ValueError, match=known):
        tm_core.lobes(STACK, 0.5, model="x")
    with pytest.raises(TypeError, match="model: must be a name"):
        tm_core.lobes(STACK, 0.5, model=3)  # type: ignore[arg-type]  # the point: a wrong type


def test_registered_names_a_model_inside_a_with_block_only():
    with MODELS.registered("tm6-again", tm6.stack_to_lobes) as name:
        assert name in MODELS and list(MODELS)[-1] == name
        np.testing.assert_array_equal(tm_core.albedo(STACK, 0.5, model=name),
                                      tm_core.albedo(STACK, 0.5, model="tm6"))
        with (pytest.raises(ValueError, match="already registered"),
              MODELS.registered("tmx", tm6.stack_to_lobes)):
            pass
    assert "tm6-again" not in MODELS and len(MODELS) == 3
