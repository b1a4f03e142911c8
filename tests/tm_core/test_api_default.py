"""tm_core.api: ``DEFAULT_MODEL`` is tmx for every entry point; ``model="tm6"`` is still tm6."""

from __future__ import annotations

import numpy as np
import pytest

import tm_core
from tm_core import Conductor, Dielectric, Medium, Stack
from tm_core.models import tm6, tmx
from tm_core.api import DEFAULT_MODEL, MODELS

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
