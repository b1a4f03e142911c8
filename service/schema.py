"""The stack schema: one pydantic definition of the JSON stack, shared by the CLI and the HTTP API.

Entry points
------------
parse_stack(data) -> tm_core.Stack
    Parse JSON text/bytes or an already-decoded dict; raises :class:`StackError`.
parse_spec(data) -> StackSpec
    The same, stopping at the validated pydantic model.
StackSpec
    The pydantic model (``StackSpec.model_json_schema()`` is the published JSON Schema);
    ``spec.to_core()`` builds the ``tm_core.Stack``.
load_json(text) -> Any
    Decode JSON text (both front ends: the CLI's files and the HTTP bodies' syntax errors), with
    the line and column of a syntax error and a trailing comma named as such.
problems_from_validation_error(exc), problems_from_error_dicts(errors) -> list[Problem]
    Turn a pydantic ``ValidationError`` or its error dicts (for example those FastAPI reports
    for a request body holding a ``StackSpec``) into our ``layers[1].g: must be in (-1, 1)``
    problems.

The schema accepts a diffuse base for the Monte Carlo reference; whether a model can evaluate a
stack is checked by :func:`service.operations.stacks.check_model_support`.

(Over 600 lines: the one schema of every layer type, its messages and the JSON decoding both
front ends share are kept together, so that the published schema and the validator cannot drift.)

Every problem names the field with a path (``layers[1].g``, ``layers[0].sigma_a[2]``) and the
rule it breaks in our words, never pydantic's "Input should be ...".

Example
-------
>>> stack = parse_stack('{"name": "gold", "layers": [{"type": "conductor", "material": "gold"}]}')
>>> stack.layers[0].ior
(0.188, 0.544, 1.332)
>>> try:
...     parse_stack({"layers": [{"type": "medium", "thickness": 1, "sigma_s": 1, "g": 1.0},
...                             {"type": "conductor", "material": "gold"}]})
... except StackError as e:
...     print(e)
layers[0].g: must be in (-1, 1)
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from pydantic.json_schema import JsonDict
from pydantic_core import PydanticCustomError

import tm_core
from tm_core.presets import PRESET_WAVELENGTHS_NM, PRESETS

__all__ = [
    "INDEX_RANGE",
    "MAX_EXTENT",
    "MAX_LAYERS",
    "MAX_NAME_CHARS",
    "ConductorSpec",
    "DielectricSpec",
    "DiffuseSpec",
    "Integer",
    "LayerSpec",
    "MediumSpec",
    "Number",
    "Problem",
    "StackError",
    "StackSpec",
    "TextureRef",
    "exact",
    "load_json",
    "parse_spec",
    "parse_stack",
    "problems_from_error_dicts",
    "problems_from_validation_error",
    "textured_stack_schema",
]

#: Upper bound on the number of layers in one stack (a guard against abuse, not a model limit).
MAX_LAYERS = 64
#: Upper bound on the characters of a stack name (the exporters sanitise the name further).
MAX_NAME_CHARS = 256

LAYER_TYPES = ("dielectric", "medium", "conductor", "diffuse")
_KNOWN_PRESETS = ", ".join(sorted(PRESETS))


# --------------------------------------------------------------------------------------------
# Problems and the error type
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Problem:
    """One violated rule: ``loc`` is a field path such as ``layers[1].g`` ("" for the document)."""

    loc: str
    msg: str

    def __str__(self) -> str:
        return f"{self.loc}: {self.msg}" if self.loc else self.msg


class StackError(ValueError):
    """A stack document that is not valid; ``problems`` lists every violated rule found."""

    def __init__(self, problems: Sequence[Problem]) -> None:
        self.problems: list[Problem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


# --------------------------------------------------------------------------------------------
# Field types
# --------------------------------------------------------------------------------------------

# Strict: a JSON string "1.5" or a boolean is not a number; NaN and infinities are rejected.
Number = Annotated[float, Strict(), Field(allow_inf_nan=False)]


def _integral(value: Any) -> Any:
    """8.0 -> 8: JSON has one number type, and JSON Schema's "integer" is any number with no
    fractional part, so the published schema accepts 8.0 where an integer is asked for."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


#: An integer field: a JSON number with no fractional part (8 or 8.0); not a string, a boolean,
#: 8.5 or infinity.
Integer = Annotated[int, BeforeValidator(_integral), Strict()]


class TextureRef(BaseModel):
    """A layer field read from an image: value = offset + scale * texel (``layertm bake``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, title="TextureRef")

    texture: Annotated[str, Strict()] = Field(
        min_length=1, max_length=4096,
        description="Image file, relative to the stack file: OpenEXR (.exr, half or float) or "
        "8/16-bit PNG (.png, texels scaled to [0, 1]).",
    )
    channel: Annotated[str, Strict()] | None = Field(
        None, min_length=1, max_length=256,
        description="Channel name (an EXR channel such as R or Y; R, G, B, A or Y for a PNG); "
        "default: the image's only channel.",
    )
    scale: Number = Field(1.0, description="value = offset + scale * texel")
    offset: Number = Field(0.0, description="value = offset + scale * texel")


#: The two forms of a numeric layer field: a number, or a texture reference (a JSON object).
_FORMS = ("number", "texture")


def _is_texture(value: Any) -> bool:
    """A texture reference: a JSON object with a ``texture`` key (or one already built)."""
    return isinstance(value, TextureRef) or (isinstance(value, dict) and "texture" in value)


def _form(value: Any) -> str:
    """``"texture"`` for a texture reference, else ``"number"`` (whose rules then name the
    problem: ``{"r": 1}`` is "must be a number, got an object")."""
    return "texture" if _is_texture(value) else "number"


def _as_triple(value: Any) -> Any:
    """Expand a number (or one texture reference) to an RGB triple; check the shape of a
    sequence (its items come later)."""
    if isinstance(value, bool):
        raise PydanticCustomError("spectral_type", "must be a number or an RGB triple [r, g, b]")
    if isinstance(value, (int, float)) or _is_texture(value):
        return (value, value, value)
    if isinstance(value, (list, tuple)):
        if len(value) != 3:
            raise PydanticCustomError(
                "spectral_length",
                "must be a number or an RGB triple [r, g, b], got {n} values",
                {"n": len(value)},
            )
        return tuple(value)
    raise PydanticCustomError("spectral_type", "must be a number or an RGB triple [r, g, b]")


#: JSON Schema keyword of each pydantic bound.
_JSON_BOUNDS = {"ge": "minimum", "gt": "exclusiveMinimum", "le": "maximum",
                "lt": "exclusiveMaximum"}


def _spectral(description: str, **bounds: float) -> Any:
    """A spectral value: a number or an RGB triple, each channel a finite number within bounds
    or a texture reference; one texture reference stands for the three channels (the JSON
    Schema states the numbers only: see ``Alpha``)."""
    item = Annotated[
        Annotated[float, Strict(), Field(allow_inf_nan=False, **bounds), Tag("number")]
        | Annotated[TextureRef, Tag("texture")],
        Discriminator(_form),
    ]
    num_schema: dict[str, Any] = {"type": "number"}
    num_schema.update((json_key, bounds[key]) for key, json_key in _JSON_BOUNDS.items()
                      if key in bounds)
    array = {"type": "array", "items": num_schema, "minItems": 3, "maxItems": 3}
    schema = {"description": description, "anyOf": [num_schema, array]}
    return Annotated[tuple[item, item, item], BeforeValidator(_as_triple), WithJsonSchema(schema)]


#: Physical range of a refractive index (real part): outside it the models' arithmetic is
#: meaningless (the fuzzer found indices such as 5e-324 that overflow the relative indices).
#: The upper bound also bounds the extinction coefficient k (schemathesis found k = 1e308
#: overflowing the conductor Fresnel terms).
INDEX_RANGE = (1e-3, 1e3)
_LO, _HI = INDEX_RANGE
#: Upper bound of a medium's thickness and coefficients: a guard against optical depths that
#: overflow float64 (schemathesis found thickness 3.5e307 with sigma_a 1e308); an optical depth
#: of 1e12 is already a semi-infinite slab for every model.
MAX_EXTENT = 1e6
#: The rule of every refractive index, as the schema states it and the errors say it.
_PHYSICAL = f"must be in [{_LO:g}, {_HI:g}] (a physical refractive index)"

_CONDUCTOR_N = (
    f"Real part n of the absolute (vacuum-referenced) complex index, in [{_LO:g}, {_HI:g}]: a "
    "number or an RGB triple. Give ior and k, or material."
)
_CONDUCTOR_K = (
    f"Extinction coefficient k of the absolute complex index, in [0, {_HI:g}]: a number or an "
    "RGB triple. Give ior and k, or material."
)
#: The spectral field types. The type checker sees RGB triples: it cannot read a type built by
#: a call.
if TYPE_CHECKING:
    RGB = tuple[float | TextureRef, float | TextureRef, float | TextureRef]
    Scattering = RGB
    Absorption = RGB
    ConductorN = RGB
    ConductorK = RGB
    Albedo = RGB
else:
    Scattering = _spectral(
        f"Scattering coefficient per unit length, in [0, {MAX_EXTENT:g}]: a number or an RGB "
        "triple.", ge=0.0, le=MAX_EXTENT,
    )
    Absorption = _spectral(
        f"Absorption coefficient per unit length, in [0, {MAX_EXTENT:g}]: a number or an RGB "
        "triple.", ge=0.0, le=MAX_EXTENT,
    )
    ConductorN = _spectral(_CONDUCTOR_N, ge=_LO, le=_HI)
    ConductorK = _spectral(_CONDUCTOR_K, ge=0.0, le=_HI)
    Albedo = _spectral("Lambertian albedo, in [0, 1]: a number or an RGB triple.", ge=0.0, le=1.0)


#: The published JSON Schema of a textured field is the number's alone: the HTTP service and
#: every command but ``bake`` refuse texture references, so their documents must not offer
#: them (an OpenAPI fuzzer sends what the schema allows). ``textured_stack_schema()`` adds them
#: back for the bake's stack files.
Alpha = Annotated[
    Annotated[Number, Field(ge=0.0, le=1.0), Tag("number")]
    | Annotated[TextureRef, Tag("texture")],
    Discriminator(_form),
    WithJsonSchema({"type": "number", "minimum": 0.0, "maximum": 1.0}),
    Field(description="GGX roughness alpha (not perceptual roughness), in [0, 1]; 0 is smooth."),
]
#: The other textured scalar fields (bounds on the number; a texture's texels are checked
#: against the same bounds when it is read).
DielectricIOR = Annotated[
    Annotated[Number, Field(ge=_LO, le=_HI), Tag("number")]
    | Annotated[TextureRef, Tag("texture")],
    Discriminator(_form),
    WithJsonSchema({"type": "number", "minimum": _LO, "maximum": _HI}),
]
Thickness = Annotated[
    Annotated[Number, Field(ge=0.0, le=MAX_EXTENT), Tag("number")]
    | Annotated[TextureRef, Tag("texture")],
    Discriminator(_form),
    WithJsonSchema({"type": "number", "minimum": 0.0, "maximum": MAX_EXTENT}),
]
Asymmetry = Annotated[
    Annotated[Number, Field(gt=-1.0, lt=1.0), Tag("number")]
    | Annotated[TextureRef, Tag("texture")],
    Discriminator(_form),
    WithJsonSchema({"type": "number", "exclusiveMinimum": -1.0, "exclusiveMaximum": 1.0}),
]
#: Every textured field of each layer type: scalar (False) or spectral (True).
TEXTURED_FIELDS: dict[str, dict[str, bool]] = {
    "DielectricSpec": {"ior": False, "alpha": False},
    "MediumSpec": {"thickness": False, "sigma_s": True, "sigma_a": True, "g": False},
    "ConductorSpec": {"ior": True, "k": True, "alpha": False},
    "DiffuseSpec": {"albedo": True},
}


class _Layer(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DielectricSpec(_Layer):
    """A rough (GGX) dielectric interface; ``ior`` is the index of the material below it."""

    type: Literal["dielectric"] = Field(description="Layer type.")
    ior: DielectricIOR = Field(
        description="Absolute (real) refractive index of the material below the interface, in "
        f"[{_LO:g}, {_HI:g}].",
    )
    alpha: Alpha = 0.0


class MediumSpec(_Layer):
    """A homogeneous slab with Henyey-Greenstein scattering, index-matched to the layer above."""

    type: Literal["medium"] = Field(description="Layer type.")
    thickness: Thickness = Field(
        description=f"Slab thickness, in [0, {MAX_EXTENT:g}], in the length unit of 1/sigma "
        "(optical depth is (sigma_s + sigma_a) * thickness).",
    )
    sigma_s: Scattering
    sigma_a: Absorption = (0.0, 0.0, 0.0)
    g: Asymmetry = Field(
        0.0,
        description="Henyey-Greenstein asymmetry, in (-1, 1): > 0 forward, < 0 backward.",
    )


PresetName = Annotated[str, Strict(), WithJsonSchema({"type": "string", "enum": sorted(PRESETS)})]


#: The conductor's two forms as JSON Schema states them: a preset (the constants absent or null),
#: or both constants (the preset absent or null). A null counts as absent, as in the validator,
#: so ``{"material": null}`` alone matches neither (``required`` only asks for the key).
_NULL: JsonDict = {"type": "null"}
_PRESET_RULE: JsonDict = {
    "required": ["material"],
    "properties": {"material": {"type": "string"}, "ior": _NULL, "k": _NULL},
}
_CONSTANTS_RULE: JsonDict = {
    "required": ["ior", "k"],
    "properties": {"ior": {"not": _NULL}, "k": {"not": _NULL}, "material": _NULL},
}


class ConductorSpec(_Layer):
    """The opaque conductor base: ``ior`` and ``k`` (absolute), or a preset ``material``."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={"oneOf": [_PRESET_RULE, _CONSTANTS_RULE]},
    )

    type: Literal["conductor"] = Field(description="Layer type.")
    ior: ConductorN | None = Field(None, description=_CONDUCTOR_N)
    k: ConductorK | None = Field(None, description=_CONDUCTOR_K)
    material: PresetName | None = Field(
        None,
        description=f"Preset name instead of ior and k: one of {_KNOWN_PRESETS} (RGB bands at "
        f"{', '.join(f'{w:g}' for w in PRESET_WAVELENGTHS_NM)} nm).",
    )
    alpha: Alpha = 0.0

    @field_validator("material")
    @classmethod
    def _known_preset(cls, value: str | None) -> str | None:
        if value is not None and value not in PRESETS:
            raise PydanticCustomError(
                "unknown_preset",
                "unknown conductor preset '{name}'; known: {known}",
                {"name": value, "known": _KNOWN_PRESETS},
            )
        return value

    @model_validator(mode="after")
    def _ior_k_or_material(self) -> ConductorSpec:
        if self.material is not None:
            if self.ior is not None or self.k is not None:
                raise _rule([("", "give either a preset material or ior and k, not both")])
            return self
        missing = [name for name in ("ior", "k") if getattr(self, name) is None]
        if missing:
            raise _rule(
                [(name, "missing required field (or give a preset material)") for name in missing]
            )
        return self

    def constants(self) -> tuple[tuple[float | TextureRef, ...], tuple[float | TextureRef, ...]]:
        """The absolute (n, k) RGB triples, from the preset if one is named (a channel may be a
        texture reference)."""
        if self.material is not None:
            return PRESETS[self.material]
        if self.ior is None or self.k is None:  # excluded by _ior_k_or_material
            raise ValueError("a conductor needs ior and k, or a preset material")
        return tuple(self.ior), tuple(self.k)


class DiffuseSpec(_Layer):
    """A Lambertian base, for the Monte Carlo reference only (analytic models reject it)."""

    type: Literal["diffuse"] = Field(description="Layer type.")
    albedo: Albedo


LayerSpec = Annotated[
    DielectricSpec | MediumSpec | ConductorSpec | DiffuseSpec,
    Field(discriminator="type"),
]


def _rule(problems: list[tuple[str, str]]) -> PydanticCustomError:
    """A custom error carrying (path relative to the failing model, message) problems."""
    summary = "; ".join(f"{at}: {m}" if at else m for at, m in problems)
    return PydanticCustomError(
        "layertm_rule", "{summary}", {"summary": summary, "problems": problems}
    )


class StackSpec(BaseModel):
    """A layered material: layers top to bottom, then one base (a conductor, or diffuse for mc)."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        title="layertm stack",
        json_schema_extra={
            "examples": [
                {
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
                        {
                            "type": "conductor",
                            "ior": [0.18, 0.54, 1.36],
                            "k": [3.42, 2.23, 1.86],
                            "alpha": 0.05,
                        },
                    ],
                }
            ]
        },
    )

    name: Annotated[str, Strict()] = Field(
        "", max_length=MAX_NAME_CHARS, description="Material name (used by the exporters)."
    )
    ambient_ior: Number = Field(
        1.0,
        ge=_LO,
        le=_HI,
        description=f"Refractive index of the ambient medium above the stack, in [{_LO:g}, "
        f"{_HI:g}].",
    )
    layers: list[LayerSpec] = Field(
        min_length=1,
        max_length=MAX_LAYERS,
        description=f"Layers top to bottom (1 to {MAX_LAYERS}): any number of dielectric "
        "interfaces and media, then one conductor base (or, for the mc model only, a diffuse "
        "base).",
    )

    @model_validator(mode="after")
    def _one_base_last(self) -> StackSpec:
        problems: list[tuple[str, str]] = []
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            if isinstance(layer, (ConductorSpec, DiffuseSpec)) and i != last:
                problems.append((f"layers[{i}]", f"a {layer.type} base must be the last layer"))
        if not problems and not isinstance(self.layers[last], (ConductorSpec, DiffuseSpec)):
            why = "the stack has no conductor base: the last layer must be a conductor"
            problems.append(("layers", f"{why}, got a {self.layers[last].type}"))
        if problems:
            raise _rule(problems)
        return self

    def textures(self) -> list[tuple[str, TextureRef]]:
        """Every texture reference with the path of the field it sets, in document order.

        A spectral field whose three channels read the same reference (``"sigma_a": {...}``)
        is one entry at the field's path (``layers[1].sigma_a``); a channel of its own is
        ``layers[1].sigma_a[2]``.
        """
        out: list[tuple[str, TextureRef]] = []
        for i, layer in enumerate(self.layers):
            for name in type(layer).model_fields:
                value = getattr(layer, name)
                at = f"layers[{i}].{name}"
                if isinstance(value, TextureRef):
                    out.append((at, value))
                elif isinstance(value, tuple):
                    refs = [(c, v) for c, v in enumerate(value) if isinstance(v, TextureRef)]
                    if len(refs) == 3 and len(set(value)) == 1:
                        out.append((at, value[0]))
                    else:
                        out.extend((f"{at}[{c}]", v) for c, v in refs)
        return out

    def to_core(self, values: Mapping[str, float] | None = None) -> tm_core.Stack:
        """The ``tm_core.Stack`` of this spec; spectral values always have three channels.

        ``values`` gives a number for each texture reference, keyed by the paths of
        :meth:`textures` (the bake builds the stack of one texel this way).

        Raises
        ------
        StackError
            A texture reference without a value in ``values``: only ``layertm bake`` reads
            textured stacks (one problem per reference, naming its field).
        """
        given = dict(values or {})
        missing = [at for at, _ in self.textures() if at not in given]
        if missing:
            why = "a texture reference: only 'layertm bake' reads textured stacks"
            more = f" ({len(missing) - 1} more in this stack)" if len(missing) > 1 else ""
            raise StackError([Problem(missing[0], why + more)])

        def num(value: float | TextureRef, at: str) -> float:
            return given[at] if isinstance(value, TextureRef) else value

        def rgb(value: Sequence[float | TextureRef], at: str) -> tuple[float, ...]:
            if isinstance(value[0], TextureRef) and at in given:
                return (given[at],) * 3
            return tuple(num(v, f"{at}[{c}]") for c, v in enumerate(value))

        layers: list[tm_core.stack.Layer] = []
        for i, layer in enumerate(self.layers):
            at = f"layers[{i}]"
            if isinstance(layer, DielectricSpec):
                layers.append(tm_core.Dielectric(ior=num(layer.ior, f"{at}.ior"),
                                                 alpha=num(layer.alpha, f"{at}.alpha")))
            elif isinstance(layer, MediumSpec):
                layers.append(
                    tm_core.Medium(
                        thickness=num(layer.thickness, f"{at}.thickness"),
                        sigma_s=rgb(layer.sigma_s, f"{at}.sigma_s"),
                        sigma_a=rgb(layer.sigma_a, f"{at}.sigma_a"),
                        g=num(layer.g, f"{at}.g"),
                    )
                )
            elif isinstance(layer, ConductorSpec):
                n, k = layer.constants()
                layers.append(tm_core.Conductor(ior=rgb(n, f"{at}.ior"), k=rgb(k, f"{at}.k"),
                                                alpha=num(layer.alpha, f"{at}.alpha")))
            else:
                layers.append(tm_core.Diffuse(albedo=rgb(layer.albedo, f"{at}.albedo")))
        return tm_core.Stack(layers=tuple(layers), ambient_ior=self.ambient_ior, name=self.name)


def textured_stack_schema() -> dict[str, Any]:
    """The JSON Schema of a stack file for ``layertm bake``: :class:`StackSpec`'s, with every
    field of ``TEXTURED_FIELDS`` also taking a :class:`TextureRef` (a spectral field: one for
    its three channels, or one per channel)."""
    schema = StackSpec.model_json_schema()
    ref = {"$ref": "#/$defs/TextureRef"}
    schema["$defs"]["TextureRef"] = TextureRef.model_json_schema()
    for model, fields in TEXTURED_FIELDS.items():
        props = schema["$defs"][model]["properties"]
        for name, spectral in fields.items():
            prop = props[name]
            keep = {k: prop.pop(k) for k in ("description", "title", "default") if k in prop}
            if spectral:
                options = prop.pop("anyOf")
                arrays = [o for o in options if o.get("type") == "array"]
                arrays += [o for n in options for o in n.get("anyOf", ())
                           if o.get("type") == "array"]      # the conductor's nullable form
                for option in arrays:
                    option["items"] = {"anyOf": [option["items"], ref]}
                core = {"anyOf": [*options, ref], **prop}
            else:
                core = {"anyOf": [prop, ref]}
            props[name] = {**core, **keep}
    return schema


# --------------------------------------------------------------------------------------------
# pydantic errors -> our problems
# --------------------------------------------------------------------------------------------

_TYPE_NAMES = {bool: "a boolean", str: "a string", int: "an integer", float: "a number",
               list: "a list", dict: "an object", type(None): "null"}

#: Fields whose range is stated as an interval rather than as two one-sided bounds.
_RANGES = {"alpha": "must be in [0, 1]", "g": "must be in (-1, 1)", "albedo": "must be in [0, 1]",
           "ior": _PHYSICAL, "ambient_ior": _PHYSICAL,
           "k": f"must be in [0, {_HI:g}] (a physical extinction coefficient)",
           **dict.fromkeys(("thickness", "sigma_s", "sigma_a"), f"must be in [0, {MAX_EXTENT:g}]")}


def exact(bound: float) -> str:
    """A bound as the errors print it: integers in full (4294967295, not 4.29497e+09), other
    numbers in their shortest exact form (0.001, 89.9)."""
    if isinstance(bound, int) and not isinstance(bound, bool):
        return str(bound)
    x = float(bound)
    return str(int(x)) if x.is_integer() and abs(x) < 2**53 else repr(x)


def _got(value: Any) -> str:
    return _TYPE_NAMES.get(type(value), type(value).__name__)


def _untagged(loc: Sequence[str | int]) -> list[str | int]:
    """``loc`` without pydantic's union tags: the layer type after ``layers[i]`` and the form
    (``number`` / ``texture``) of a numeric field (a texture reference's own ``texture`` field,
    which follows the form tag, stays)."""
    out: list[str | int] = []
    for i, part in enumerate(loc):
        if (
            i >= 2
            and isinstance(loc[i - 1], int)
            and loc[i - 2] == "layers"
            and part in LAYER_TYPES
        ):
            continue
        if part in _FORMS and i >= 1 and loc[i - 1] not in _FORMS and loc[i - 1] != "layers":
            continue
        out.append(part)
    return out


def _path(loc: Sequence[str | int]) -> str:
    """('layers', 1, 'medium', 'g') -> 'layers[1].g' (union tags dropped: :func:`_untagged`)."""
    out = ""
    for part in _untagged(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _join(base: str, rel: str) -> str:
    if not rel:
        return base
    if not base or rel.startswith("["):
        return base + rel
    return f"{base}.{rel}"


def _field_name(loc: Sequence[str | int]) -> str | None:
    names = [p for p in _untagged(loc) if isinstance(p, str)]
    return names[-1] if names else None


def _message(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    loc = err["loc"]
    value = err.get("input")
    field = _field_name(loc)
    if kind == "missing":
        return "missing required field"
    if kind == "extra_forbidden":
        return "unknown field"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        if isinstance(value, float) and not isinstance(value, bool):
            return f"must be an integer, got {value!r}"  # 8.5 or inf
        return f"must be an integer, got {_got(value)}"
    if kind in ("float_type", "float_parsing"):
        if isinstance(value, int) and not isinstance(value, bool):
            return "must be finite (no NaN or infinity)"  # an integer beyond float range
        return f"must be a number, got {_got(value)}"
    if kind == "bool_type":
        return f"must be true or false, got {_got(value)}"
    if kind == "finite_number":
        return "must be finite (no NaN or infinity)"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        if field in _RANGES:
            return _RANGES[field]
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[kind]
        return f"must be {op} {exact(next(iter(ctx.values())))}"
    if kind in ("string_type", "string_sub_type"):
        return f"must be a string, got {_got(value)}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "string_too_long":
        return f"must be at most {ctx.get('max_length')} characters"
    if kind == "list_type":
        return f"must be a list of layers, got {_got(value)}"
    if kind == "too_short" and tuple(loc) == ("layers",):
        return "the stack is empty; it needs at least a conductor base"
    if kind == "too_long" and tuple(loc) == ("layers",):
        return f"at most {MAX_LAYERS} layers are allowed, got {ctx.get('actual_length')}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"must be an object, got {_got(value)}"
    if kind == "union_tag_invalid":
        return f"unknown layer type {ctx.get('tag')!r}; must be one of {', '.join(LAYER_TYPES)}"
    if kind == "union_tag_not_found":
        return f"missing required field (the layer type: one of {', '.join(LAYER_TYPES)})"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}"
    # Our own PydanticCustomErrors already speak our language; anything else falls back to
    # pydantic's wording rather than being hidden.
    return str(err["msg"])


def problems_from_validation_error(exc: ValidationError) -> list[Problem]:
    """Our field-path problems for every error in a pydantic ``ValidationError``."""
    return problems_from_error_dicts(exc.errors(include_url=False))


def problems_from_error_dicts(errors: Iterable[Mapping[str, Any]]) -> list[Problem]:
    """The same for pydantic's error dicts (``ValidationError.errors()``, FastAPI's errors)."""
    problems: list[Problem] = []
    for err in errors:
        loc = tuple(err["loc"])
        # FastAPI prefixes body errors with ("body",); drop it so paths match the document.
        if loc and loc[0] == "body":
            loc = loc[1:]
        base = _path(loc)
        if err["type"] == "layertm_rule":
            for rel, msg in err["ctx"]["problems"]:
                problems.append(Problem(_join(base, rel), msg))
            continue
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            base = _join(base, "type")
        problems.append(Problem(base, _message(err)))
    return _merge_channels(problems)


def _merge_channels(problems: list[Problem]) -> list[Problem]:
    """Report ``x[0]``, ``x[1]``, ``x[2]`` with one shared message once, as ``x`` (and
    ``x[0].scale`` ... once as ``x.scale``: one texture reference stands for three channels)."""
    out: list[Problem] = []
    i = 0
    while i < len(problems):
        p = problems[i]
        trio = problems[i : i + 3]
        head, sep, tail = p.loc.rpartition("[0]")   # the channel index: the last one
        if (
            sep
            and "." in head                            # a field's channels, not layers[0..2]
            and "[" not in tail
            and len(trio) == 3
            and [q.loc for q in trio] == [f"{head}[{c}]{tail}" for c in range(3)]
            and len({q.msg for q in trio}) == 1
        ):
            out.append(Problem(head + tail, p.msg))
            i += 3
        else:
            out.append(p)
            i += 1
    return out


# --------------------------------------------------------------------------------------------
# Parsing entry points
# --------------------------------------------------------------------------------------------


def _syntax_error(e: json.JSONDecodeError) -> str:
    """``invalid JSON at line L, column C: why``; a trailing comma is named, at the comma."""
    doc, pos = e.doc, e.pos
    if pos < len(doc) and doc[pos] in "]}":
        before = doc[:pos].rstrip()
        if before.endswith(","):
            comma = len(before) - 1
            line = doc.count("\n", 0, comma) + 1
            column = comma - (doc.rfind("\n", 0, comma) + 1) + 1
            closing = "array" if doc[pos] == "]" else "object"
            return (
                f"invalid JSON at line {line}, column {column}: trailing comma before the end of "
                f"the {closing} (JSON allows none)"
            )
    return f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}"


def load_json(data: bytes | bytearray | str) -> Any:
    """Decode JSON text as both front ends do; raises :class:`StackError` naming line and column.

    ``json.loads`` reads NaN/Infinity literals (and overflowing numbers as inf), so the schema
    can reject them with a field path instead of a bare syntax error.
    """
    if isinstance(data, (bytes, bytearray)):
        try:
            data = bytes(data).decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise StackError([Problem("", f"not UTF-8 text (byte {e.start})")]) from None
    try:
        return json.loads(data)
    except json.JSONDecodeError as e:
        raise StackError([Problem("", _syntax_error(e))]) from None
    except RecursionError:
        raise StackError([Problem("", "invalid JSON: nested too deeply")]) from None


def _decode(data: bytes | str | Mapping[str, Any]) -> Any:
    if isinstance(data, Mapping):
        return dict(data)
    if not isinstance(data, (bytes, bytearray, str)):
        return data  # an already-decoded document of the wrong kind: parse_spec names it
    return load_json(data)


def parse_spec(data: bytes | str | Mapping[str, Any]) -> StackSpec:
    """Validate a stack document (JSON text, bytes or a decoded dict) into a :class:`StackSpec`.

    Raises
    ------
    StackError
        With one :class:`Problem` per violated rule (field path and rule).
    """
    doc = _decode(data)
    if not isinstance(doc, dict):
        raise StackError([Problem("", f"the stack must be a JSON object, got {_got(doc)}")])
    try:
        return StackSpec.model_validate(doc)
    except ValidationError as e:
        raise StackError(problems_from_validation_error(e)) from None


def parse_stack(data: bytes | str | Mapping[str, Any]) -> tm_core.Stack:
    """Validate a stack document and build its ``tm_core.Stack`` (see :func:`parse_spec`)."""
    spec = parse_spec(data)
    try:
        return spec.to_core()
    except StackError:
        raise
    except ValueError as e:  # the core's own checks; the schema should have caught everything
        raise StackError([Problem("", str(e))]) from None
