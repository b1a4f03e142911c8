"""The stack schema: every rejection rule with its exact message, accepted stacks, presets."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

import tm_core
from service.operations.stacks import check_model_support
from service.schema import (
    INDEX_RANGE,
    MAX_EXTENT,
    MAX_LAYERS,
    Problem,
    StackError,
    StackSpec,
    TextureRef,
    exact,
    load_json,
    parse_spec,
    parse_stack,
    problems_from_validation_error,
    textured_stack_schema,
)
from tm_core.presets import PRESET_SOURCES, PRESETS

PHYSICAL = "must be in [0.001, 1000] (a physical refractive index)"
EXTINCTION = "must be in [0, 1000] (a physical extinction coefficient)"
EXTENT = "must be in [0, 1e+06]"

GOLD = {"type": "conductor", "material": "gold", "alpha": 0.05}
DUSTY_GOLD = {
    "name": "dusty_gold",
    "ambient_ior": 1.0,
    "layers": [
        {"type": "dielectric", "ior": 1.5, "alpha": 0.1},
        {
            "type": "medium",
            "thickness": 1.0,
            "sigma_s": 0.755,
            "sigma_a": [0.0, 0.1, 0.3],
            "g": 0.9,
        },
        {"type": "conductor", "ior": [0.18, 0.54, 1.36], "k": [3.42, 2.23, 1.86], "alpha": 0.05},
    ],
}


def with_layer(i: int, **changes: object) -> dict:
    doc = copy.deepcopy(DUSTY_GOLD)
    for key, value in changes.items():
        if value is DELETE:
            del doc["layers"][i][key]
        else:
            doc["layers"][i][key] = value
    return doc


DELETE = object()


def problems(doc: object) -> list[str]:
    with pytest.raises(StackError) as info:
        parse_stack(doc)  # type: ignore[arg-type]  # wrong documents on purpose
    lines = str(info.value).splitlines()
    assert lines == [str(p) for p in info.value.problems]
    return lines


# --------------------------------------------------------------------------- accepted stacks


def test_the_dusty_gold_example_builds_the_core_stack_with_three_channels():
    stack = parse_stack(json.dumps(DUSTY_GOLD))
    assert stack.name == "dusty_gold"
    assert stack.ambient_ior == 1.0
    coat, medium, base = stack.layers
    assert coat == tm_core.Dielectric(ior=1.5, alpha=0.1)
    assert medium.sigma_s == (0.755, 0.755, 0.755)  # a number is expanded to RGB
    assert medium.sigma_a == (0.0, 0.1, 0.3)
    assert medium.g == 0.9
    assert base.ior == (0.18, 0.54, 1.36) and base.k == (3.42, 2.23, 1.86)
    assert base.alpha == 0.05
    assert stack.n_channels == 3


def test_bytes_str_and_dict_inputs_agree():
    text = json.dumps(DUSTY_GOLD)
    assert parse_stack(text) == parse_stack(text.encode()) == parse_stack(DUSTY_GOLD)


def test_defaults():
    stack = parse_stack({"layers": [{"type": "medium", "thickness": 2, "sigma_s": 1}, GOLD]})
    medium = stack.layers[0]
    assert (medium.sigma_a, medium.g) == ((0.0, 0.0, 0.0), 0.0)
    assert stack.ambient_ior == 1.0 and stack.name == ""
    bare = parse_stack(
        {"layers": [{"type": "dielectric", "ior": 1.4}, {"type": "conductor", "ior": 1, "k": 2}]}
    )
    assert bare.layers[0].alpha == 0.0 and bare.layers[1].alpha == 0.0


def test_integers_are_numbers_and_boundaries_are_inclusive_where_documented():
    doc = {
        "layers": [
            {"type": "dielectric", "ior": 2, "alpha": 1},
            {"type": "medium", "thickness": 0, "sigma_s": 0, "sigma_a": [0, 0, 0], "g": -0.999},
            {"type": "conductor", "ior": 1, "k": 0, "alpha": 0},
        ]
    }
    stack = parse_stack(doc)
    assert stack.layers[0].alpha == 1.0 and stack.layers[1].thickness == 0.0


def test_many_layers_and_consecutive_media_are_accepted():
    layers = []
    for i in range(31):
        layers.append({"type": "dielectric", "ior": 1.3 + 0.01 * i, "alpha": 0.1})
        layers.append({"type": "medium", "thickness": 0.1, "sigma_s": 0.5})
    layers.append(GOLD)
    assert len(layers) == 63
    assert len(parse_stack({"layers": layers}).layers) == 63
    media = [{"type": "medium", "thickness": 0.5, "sigma_s": 1, "g": 0.3}] * 2 + [GOLD]
    assert len(parse_stack({"layers": media}).layers) == 3


def test_diffuse_base_is_accepted_by_the_schema_but_not_by_tm6_or_belcour():
    stack = parse_stack(
        {"layers": [{"type": "dielectric", "ior": 1.5}, {"type": "diffuse", "albedo": 0.8}]}
    )
    assert isinstance(stack.layers[-1], tm_core.Diffuse)
    check_model_support(stack, "mc")
    for model in ("tm6", "belcour"):
        with pytest.raises(StackError) as info:
            check_model_support(stack, model)
        assert str(info.value) == (
            f"layers[1]: a diffuse base is not supported by {model} (only the mc model accepts it)"
        )
    check_model_support(parse_stack(DUSTY_GOLD), "tm6")


# --------------------------------------------------------------------------- rejections


@pytest.mark.parametrize(
    ("doc", "expected"),
    [
        # missing / unknown fields
        (with_layer(1, thickness=DELETE), ["layers[1].thickness: missing required field"]),
        ({"name": "x"}, ["layers: missing required field"]),
        (with_layer(1, colour=1), ["layers[1].colour: unknown field"]),
        ({**DUSTY_GOLD, "extra": 1}, ["extra: unknown field"]),
        (
            with_layer(2, ior=DELETE, k=DELETE),
            [
                "layers[2].ior: missing required field (or give a preset material)",
                "layers[2].k: missing required field (or give a preset material)",
            ],
        ),
        (
            with_layer(2, material="gold"),
            ["layers[2]: give either a preset material or ior and k, not both"],
        ),
        (
            with_layer(0, type=DELETE),
            [
                "layers[0].type: missing required field "
                "(the layer type: one of dielectric, medium, conductor, diffuse)"
            ],
        ),
        (
            with_layer(0, type="coat"),
            [
                "layers[0].type: unknown layer type 'coat'; "
                "must be one of dielectric, medium, conductor, diffuse"
            ],
        ),
        # wrong types
        (with_layer(0, ior="1.5"), ["layers[0].ior: must be a number, got a string"]),
        (with_layer(0, alpha=True), ["layers[0].alpha: must be a number, got a boolean"]),
        (with_layer(1, g=None), ["layers[1].g: must be a number, got null"]),
        (
            with_layer(1, sigma_a=[0.0, 0.1]),
            ["layers[1].sigma_a: must be a number or an RGB triple [r, g, b], got 2 values"],
        ),
        (
            with_layer(1, sigma_s={"r": 1}),
            ["layers[1].sigma_s: must be a number or an RGB triple [r, g, b]"],
        ),
        (
            with_layer(1, sigma_a=[0.0, "0.1", 0.3]),
            ["layers[1].sigma_a[1]: must be a number, got a string"],
        ),
        ({**DUSTY_GOLD, "name": 7}, ["name: must be a string, got an integer"]),
        (
            {**DUSTY_GOLD, "layers": {"type": "conductor"}},
            ["layers: must be a list of layers, got an object"],
        ),
        ({**DUSTY_GOLD, "layers": [3]}, ["layers[0]: must be an object, got an integer"]),
        # NaN / inf
        (with_layer(1, g=float("nan")), ["layers[1].g: must be finite (no NaN or infinity)"]),
        (
            with_layer(1, thickness=float("inf")),
            ["layers[1].thickness: must be finite (no NaN or infinity)"],
        ),
        (
            with_layer(2, k=[3.42, float("-inf"), 1.86]),
            ["layers[2].k[1]: must be finite (no NaN or infinity)"],
        ),
        # negative thickness or sigma
        (with_layer(1, thickness=-0.1), [f"layers[1].thickness: {EXTENT}"]),
        (with_layer(1, sigma_s=-1), [f"layers[1].sigma_s: {EXTENT}"]),
        (with_layer(1, sigma_a=[0.0, -0.1, 0.3]), [f"layers[1].sigma_a[1]: {EXTENT}"]),
        # optical depths that overflow float64 (thickness 3.5e307, sigma_a 1e308)
        (with_layer(1, thickness=3.5e307), [f"layers[1].thickness: {EXTENT}"]),
        (with_layer(1, sigma_a=[1e308, 0.1, 0.3]), [f"layers[1].sigma_a[0]: {EXTENT}"]),
        # alpha outside [0, 1]
        (with_layer(0, alpha=1.5), ["layers[0].alpha: must be in [0, 1]"]),
        (with_layer(2, alpha=-0.01), ["layers[2].alpha: must be in [0, 1]"]),
        # |g| >= 1
        (with_layer(1, g=1.0), ["layers[1].g: must be in (-1, 1)"]),
        (with_layer(1, g=-1.0), ["layers[1].g: must be in (-1, 1)"]),
        # ior <= 0 (below the physical range)
        (with_layer(0, ior=0.0), [f"layers[0].ior: {PHYSICAL}"]),
        (with_layer(2, ior=[0.18, -0.54, 1.36]), [f"layers[2].ior[1]: {PHYSICAL}"]),
        (with_layer(2, k=-1), [f"layers[2].k: {EXTINCTION}"]),
        (with_layer(2, k=[3.42, 1.0e308, 1.86]), [f"layers[2].k[1]: {EXTINCTION}"]),
        ({**DUSTY_GOLD, "ambient_ior": 0}, [f"ambient_ior: {PHYSICAL}"]),
        # diffuse albedo
        (
            {"layers": [{"type": "diffuse", "albedo": [0.5, 1.2, 0.5]}]},
            ["layers[0].albedo[1]: must be in [0, 1]"],
        ),
        # conductor not last or missing
        (
            {"layers": [GOLD, {"type": "dielectric", "ior": 1.5}, GOLD]},
            ["layers[0]: a conductor base must be the last layer"],
        ),
        (
            {
                "layers": [
                    {"type": "dielectric", "ior": 1.5},
                    {"type": "medium", "thickness": 1, "sigma_s": 1},
                ]
            },
            [
                "layers: the stack has no conductor base: the last layer must be a conductor, "
                "got a medium"
            ],
        ),
        # empty stack, too many layers
        ({"layers": []}, ["layers: the stack is empty; it needs at least a conductor base"]),
        (
            {"layers": [{"type": "dielectric", "ior": 1.5}] * MAX_LAYERS + [GOLD]},
            [f"layers: at most {MAX_LAYERS} layers are allowed, got {MAX_LAYERS + 1}"],
        ),
        # unknown preset: lists the known ones
        (
            {"layers": [{"type": "conductor", "material": "unobtainium"}]},
            [
                "layers[0].material: unknown conductor preset 'unobtainium'; known: "
                "aluminium, chromium, copper, gold, silver, titanium"
            ],
        ),
        # not an object at all
        ([1, 2], ["the stack must be a JSON object, got a list"]),
    ],
)
def test_rejection_messages(doc, expected):
    text_or_list = doc if isinstance(doc, list) else json.dumps(doc, allow_nan=True)
    assert problems(text_or_list) == expected


def test_every_problem_is_reported_at_once():
    doc = with_layer(1, thickness=-1, g=2)
    doc["layers"][0]["alpha"] = 3
    assert problems(doc) == [
        "layers[0].alpha: must be in [0, 1]",
        f"layers[1].thickness: {EXTENT}",
        "layers[1].g: must be in (-1, 1)",
    ]


def test_invalid_json_names_line_and_column():
    text = '{\n  "layers": [\n    {"type": "dielectric" "ior": 1.5}\n  ]\n}'
    assert problems(text) == ["invalid JSON at line 3, column 27: Expecting ',' delimiter"]
    assert problems(b"\xff\xfe{") == ["not UTF-8 text (byte 0)"]


@pytest.mark.parametrize(
    ("text", "where", "closing"),
    [
        ('{\n  "layers": [\n    {"type": "dielectric", "ior": 1.5,}\n  ]\n}', "3, column 38",
         "object"),
        ('{"layers": [{"type": "conductor", "material": "gold"},\n\n  ]}', "1, column 54",
         "array"),
    ],
)
def test_a_trailing_comma_is_named_at_the_comma(text, where, closing):
    # json.loads says "Expecting property name enclosed in double quotes" / "Expecting value"
    # at the closing bracket, which sends a reader looking for a missing name
    assert problems(text) == [
        f"invalid JSON at line {where}: trailing comma before the end of the {closing} (JSON "
        "allows none)"
    ]


def test_load_json_is_the_decoder_of_parse_spec():
    assert load_json(b'\xef\xbb\xbf{"a": [1, NaN]}')["a"][0] == 1  # BOM, NaN literal read
    with pytest.raises(StackError) as info:
        load_json("[1,]")
    assert str(info.value) == (
        "invalid JSON at line 1, column 3: trailing comma before the end of the array (JSON "
        "allows none)"
    )


def test_bounds_print_exactly():
    assert [exact(b) for b in (2**32 - 1, 0.001, 1000.0, 89.9, 1e-300)] == [
        "4294967295", "0.001", "1000", "89.9", "1e-300"
    ]


def test_pathological_json():
    assert problems("[" * 100_000) == ["invalid JSON: nested too deeply"]
    huge = json.dumps(DUSTY_GOLD).replace('"ior": 1.5', '"ior": 1' + "0" * 400)
    assert problems(huge) == ["layers[0].ior: must be finite (no NaN or infinity)"]
    assert problems('"gold"') == ["the stack must be a JSON object, got a string"]
    assert problems("") == ["invalid JSON at line 1, column 1: Expecting value"]


def test_nan_and_infinity_literals_in_json_text_are_field_errors():
    text = json.dumps(DUSTY_GOLD).replace('"g": 0.9', '"g": NaN')
    text = text.replace('"thickness": 1.0', '"thickness": 1e999')
    assert problems(text) == [
        "layers[1].thickness: must be finite (no NaN or infinity)",
        "layers[1].g: must be finite (no NaN or infinity)",
    ]


def test_messages_never_leak_pydantic_wording():
    medium = {"type": "medium", "thickness": "1", "sigma_s": [1, 2, None], "g": 5, "zz": 0}
    bad = {"name": 1, "ambient_ior": "x", "layers": [medium, {"type": "conductor"}]}
    lines = problems(bad)
    assert len(lines) >= 6
    for line in lines:
        assert "Input should" not in line and "Field required" not in line
        assert re.match(r"^[a-z_]+(\[\d+\])?(\.[a-z_]+(\[\d+\])?)*: ", line), line


def test_problems_from_a_fastapi_style_body_error():
    from pydantic import ValidationError

    with pytest.raises(ValidationError) as info:
        StackSpec.model_validate(with_layer(1, g=1.5))
    expected = [Problem("layers[1].g", "must be in (-1, 1)")]
    assert problems_from_validation_error(info.value) == expected


# --------------------------------------------------------------------------- presets


def test_presets_resolve_to_their_constants():
    for name, (n, k) in PRESETS.items():
        stack = parse_stack({"layers": [{"type": "conductor", "material": name, "alpha": 0.2}]})
        base = stack.layers[0]
        assert base.ior == n and base.k == k and base.alpha == 0.2
        assert PRESET_SOURCES[name]
    assert {"gold", "silver", "copper", "aluminium", "chromium", "titanium"} <= set(PRESETS)


def test_preset_normal_incidence_reflectance_matches_the_documented_table():
    doc = tm_core.presets.__doc__
    for name, (n, k) in PRESETS.items():
        n, k = np.asarray(n), np.asarray(k)
        f0 = ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2)
        row = next(line for line in doc.splitlines() if line.startswith(name + " "))
        documented = [float(x) for x in row.replace(",", " ").split()[-3:]]
        np.testing.assert_allclose(f0, documented, atol=6e-4, err_msg=name)
        # and the row's n, k columns are the data
        numbers = [float(x) for x in re.findall(r"\d+\.\d+", row)]
        np.testing.assert_allclose(numbers[:6], [*n, *k], err_msg=name)
    f0 = {}
    for name, (n, k) in PRESETS.items():
        n, k = np.array(n), np.array(k)
        f0[name] = ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2)
    assert f0["gold"][0] > 0.9 > f0["gold"][1] > f0["gold"][2]  # yellow
    assert f0["copper"][0] > f0["copper"][1] > f0["copper"][2]  # red-orange
    assert min(f0["silver"]) > 0.95 and min(f0["aluminium"]) > 0.9
    assert min(f0["chromium"]) > 0.5 and max(f0["chromium"]) < 0.6


def test_unknown_preset_in_the_core_helper_lists_known_names():
    known = "known: aluminium, chromium, copper, gold, silver, titanium"
    with pytest.raises(ValueError, match=known):
        tm_core.presets.preset("brass")


# --------------------------------------------------------------------------- JSON Schema


def test_json_schema_is_generated_with_descriptions():
    schema = StackSpec.model_json_schema()
    assert schema["title"] == "layertm stack"
    assert set(schema["properties"]) == {"name", "ambient_ior", "layers"}
    assert schema["properties"]["layers"]["maxItems"] == MAX_LAYERS
    defs = schema["$defs"]
    assert set(defs) == {"DielectricSpec", "MediumSpec", "ConductorSpec", "DiffuseSpec"}
    for name, model in defs.items():
        assert model["additionalProperties"] is False, name
        for prop, sub in model["properties"].items():
            assert sub.get("description"), f"{name}.{prop} has no description"
    medium = defs["MediumSpec"]["properties"]
    assert medium["g"]["exclusiveMinimum"] == -1 and medium["g"]["exclusiveMaximum"] == 1
    assert "length unit" in medium["thickness"]["description"]
    sigma = medium["sigma_s"]["anyOf"]
    assert sigma[0] == {"type": "number", "minimum": 0.0, "maximum": MAX_EXTENT}
    assert sigma[1]["minItems"] == sigma[1]["maxItems"] == 3
    assert defs["ConductorSpec"]["properties"]["material"]["anyOf"][0]["enum"] == sorted(PRESETS)
    # the published example is itself valid
    for example in schema["examples"]:
        parse_spec(example)
    json.dumps(schema)  # serialisable


@pytest.mark.parametrize(
    ("data", "problem"),
    [
        (with_layer(0, ior=5e-324), f"layers[0].ior: {PHYSICAL}"),
        (with_layer(2, ior=[0.18, 2e3, 1.36]), f"layers[2].ior[1]: {PHYSICAL}"),
        (with_layer(2, ior=2e3), f"layers[2].ior: {PHYSICAL}"),
        ({**DUSTY_GOLD, "ambient_ior": 1e-9}, f"ambient_ior: {PHYSICAL}"),
    ],
)
def test_indices_must_be_physical(data, problem):
    # Denormal or huge indices pass "> 0" but overflow the relative indices the models use.
    with pytest.raises(StackError) as exc:
        parse_stack(data)
    assert [str(p) for p in exc.value.problems] == [problem]


def test_the_published_schema_states_the_index_range():
    # what the validator accepts is what the schema says (an OpenAPI fuzzer relies on it)
    defs = StackSpec.model_json_schema()["$defs"]
    lo, hi = INDEX_RANGE
    assert defs["DielectricSpec"]["properties"]["ior"] | {"minimum": lo, "maximum": hi} == (
        defs["DielectricSpec"]["properties"]["ior"]
    )
    assert StackSpec.model_json_schema()["properties"]["ambient_ior"]["minimum"] == lo
    [conductor_n, _null] = defs["ConductorSpec"]["properties"]["ior"]["anyOf"]
    number, triple = conductor_n["anyOf"]
    assert (number["minimum"], number["maximum"]) == (triple["items"]["minimum"], hi) == (lo, hi)
    for value in (lo, hi):
        parse_stack(with_layer(0, ior=value))


# --------------------------------------------------------------------------- texture references

THICKNESS_MAP = {"texture": "dust.exr", "channel": "R", "scale": 2.0, "offset": 0.1}


def test_a_numeric_field_may_be_a_texture_reference_listed_with_its_path():
    doc = with_layer(1, thickness=THICKNESS_MAP, sigma_a=[0.0, {"texture": "a.png"}, 0.3],
                     sigma_s={"texture": "s.exr"})
    doc["layers"][0]["alpha"] = {"texture": "coat.png", "channel": "G"}
    spec = parse_spec(doc)
    assert [(at, ref.texture) for at, ref in spec.textures()] == [
        ("layers[0].alpha", "coat.png"), ("layers[1].thickness", "dust.exr"),
        ("layers[1].sigma_s", "s.exr"), ("layers[1].sigma_a[1]", "a.png")]
    ref = spec.textures()[1][1]
    assert (ref.channel, ref.scale, ref.offset) == ("R", 2.0, 0.1)
    values = {"layers[0].alpha": 0.2, "layers[1].thickness": 3.0, "layers[1].sigma_s": 0.5,
              "layers[1].sigma_a[1]": 0.25}
    coat, medium, _ = spec.to_core(values).layers
    assert coat == tm_core.Dielectric(ior=1.5, alpha=0.2)
    assert (medium.thickness, medium.sigma_s, medium.sigma_a) == (3.0, (0.5,) * 3,
                                                                   (0.0, 0.25, 0.3))


def test_other_commands_refuse_a_textured_stack_in_one_line_naming_the_field():
    doc = with_layer(1, thickness=THICKNESS_MAP, g={"texture": "g.exr"})
    assert problems(doc) == ["layers[1].thickness: a texture reference: only 'layertm bake' "
                             "reads textured stacks (1 more in this stack)"]


@pytest.mark.parametrize(
    ("ref", "expected"),
    [
        ({"texture": ""}, "layers[1].{f}.texture: must not be empty"),
        ({"texture": 3}, "layers[1].{f}.texture: must be a string, got an integer"),
        ({"texture": "a.exr", "scale": "2"}, "layers[1].{f}.scale: must be a number, got a string"),
        ({"texture": "a.exr", "gain": 1}, "layers[1].{f}.gain: unknown field"),
        ({"texture": "a.exr", "offset": float("nan")},
         "layers[1].{f}.offset: must be finite (no NaN or infinity)"),
    ],
)
@pytest.mark.parametrize("field", ["thickness", "sigma_s"])
def test_a_bad_texture_reference_is_named_by_its_path(ref, expected, field):
    # a spectral field's one reference stands for its three channels: one message, not three
    assert problems(with_layer(1, **{field: ref})) == [expected.format(f=field)]


def test_an_object_that_is_no_texture_reference_keeps_the_number_messages():
    assert problems(with_layer(1, thickness={"r": 1})) == [
        "layers[1].thickness: must be a number, got an object"]
    assert problems(with_layer(1, g=1.5)) == ["layers[1].g: must be in (-1, 1)"]


def test_three_channels_with_one_problem_are_one_problem_on_any_layer():
    doc = with_layer(2, ior=1e400, k=3)
    assert problems(json.dumps(doc, allow_nan=True).replace("Infinity", "1e400")) == [
        "layers[2].ior: must be finite (no NaN or infinity)"]
    same = {"type": "medium", "thickness": 1, "sigma_s": 1, "g": 1.5}
    assert problems({"layers": [same, same, same, GOLD]}) == [
        f"layers[{i}].g: must be in (-1, 1)" for i in range(3)]


def test_the_published_schema_offers_no_texture_references_and_the_bakes_does():
    # the HTTP service and the other commands refuse them, so their schema must not offer them
    assert "TextureRef" not in json.dumps(StackSpec.model_json_schema())
    schema = textured_stack_schema()
    ref = {"$ref": "#/$defs/TextureRef"}
    assert schema["$defs"]["TextureRef"] == TextureRef.model_json_schema()
    medium = schema["$defs"]["MediumSpec"]["properties"]
    assert medium["g"]["anyOf"] == [{"type": "number", "exclusiveMinimum": -1.0,
                                     "exclusiveMaximum": 1.0}, ref]
    assert medium["g"]["description"].startswith("Henyey-Greenstein")
    triple = medium["sigma_a"]["anyOf"][1]
    assert triple["items"]["anyOf"][1] == ref and medium["sigma_a"]["anyOf"][-1] == ref
    nullable = schema["$defs"]["ConductorSpec"]["properties"]["k"]["anyOf"]
    assert nullable[-1] == ref and nullable[0]["anyOf"][1]["items"]["anyOf"][1] == ref
    for example in schema["examples"]:
        parse_spec(example)
