"""Every shipped stack file is valid: it parses through the one schema into a tm_core.Stack
(a textured one, for ``layertm bake``, once its texture references have values)."""

from __future__ import annotations

from pathlib import Path

import pytest

import tm_core
from service.schema import parse_spec, parse_stack

ROOT = Path(__file__).resolve().parents[1] / "examples"
FILES = sorted(ROOT.rglob("*.json"))


def test_there_are_examples_and_a_validation_suite():
    names = {p.name for p in FILES}
    assert {"dusty_gold.json", "coated_gold.json"} <= names
    suite = sorted((ROOT / "validation").glob("*.json"))
    assert len(suite) >= 10
    assert {"fig1_g090.json", "fig1_g000.json"} <= {p.name for p in suite}


def _textured(path: Path) -> bool:
    """A stack for ``layertm bake``: some field is a texture reference."""
    return bool(parse_spec(path.read_bytes()).textures())


@pytest.mark.parametrize("path", [p for p in FILES if not _textured(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_example_parses(path: Path):
    stack = parse_stack(path.read_bytes())
    assert isinstance(stack, tm_core.Stack)
    assert stack.n_channels == 3
    assert isinstance(stack.layers[-1], tm_core.Conductor)  # tm6 can evaluate every example
    assert stack.name == path.stem  # the file name is the material name


@pytest.mark.parametrize("path", [p for p in FILES if _textured(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_textured_example_parses_and_its_maps_ship_with_it(path: Path):
    """A textured stack (the bake's input): every reference names a file next to it, and one
    texel's values give a valid stack (the references' offsets, texel 0)."""
    spec = parse_spec(path.read_bytes())
    refs = spec.textures()
    assert refs and spec.name == path.stem
    for field, ref in refs:
        assert (path.parent / ref.texture).is_file(), (field, ref.texture)
    stack = spec.to_core({field: ref.offset for field, ref in refs})
    assert isinstance(stack, tm_core.Stack) and isinstance(stack.layers[-1], tm_core.Conductor)


def test_fig1_stacks_are_the_paper_configuration():
    # Fig. 1 of Randrianandrasana, Callet and Lucas 2021, "Transfer matrix based layered
    # materials rendering": a unit-depth non-absorbing HG medium on smooth gold.
    for g in (0.9, 0.0):
        spec = parse_spec((ROOT / "validation" / f"fig1_g{round(g * 100):03d}.json").read_bytes())
        medium, base = spec.layers
        assert medium.type == "medium" and base.type == "conductor"
        assert (medium.thickness, medium.sigma_s, medium.sigma_a, medium.g) == (
            1.0, (0.755,) * 3, (0.0,) * 3, g)
        assert base.material == "gold" and base.alpha == 0.0


def test_validation_suite_covers_the_edge_cases():
    """No top interface; smooth and rough coats, two coats; thin and thick, back- and
    forward-scattering, absorbing media; smooth and rough bases."""
    stacks = [parse_stack(p.read_bytes()) for p in sorted((ROOT / "validation").glob("*.json"))]
    media = [m for s in stacks for m in s.layers if isinstance(m, tm_core.Medium)]
    coats = [d for s in stacks for d in s.layers if isinstance(d, tm_core.Dielectric)]
    assert any(not isinstance(s.layers[0], tm_core.Dielectric) for s in stacks)  # no top interface
    assert any(d.alpha == 0 for d in coats) and any(d.alpha >= 0.2 for d in coats)
    assert min(m.thickness for m in media) <= 0.1 and max(m.thickness for m in media) >= 5
    assert min(m.g for m in media) <= -0.5 and max(m.g for m in media) >= 0.95
    assert any(min(m.sigma_a) > 0 for m in media)
    assert any(s.base.alpha == 0 for s in stacks) and any(s.base.alpha >= 0.3 for s in stacks)
    assert any(sum(isinstance(x, tm_core.Dielectric) for x in s.layers) >= 2 for s in stacks)
