"""Evaluate an exported material with the GLSL that MaterialX generates for it, headless.

(Over 600 lines: the generator, the renderer and the reader of the written networks, view
scales included, are one harness; the tests use them together.)

The check of ``usd_export.network`` against MaterialX itself (tests/usd_export/test_glsl.py):

* :func:`generate` runs MaterialX's ``GlslShaderGenerator`` on one material of a document, with
  one bound ``directional_light`` and the chosen specular environment method (filtered
  importance sampling, FIS, or prefilter). The pixel stage's code is used as generated; the
  initial values of the material's own uniforms are taken out of the text and set before each
  draw (so materials of one structure share a program: :class:`GeneratedShader`). The vertex
  stage gets ``gl_Position`` from an extra attribute ``i_pixel`` (the output pixel of the
  sample) instead of the camera matrices, its only change.
* :class:`Renderer` compiles both stages in an OpenGL 4 core context made without a display
  (moderngl's EGL backend; Mesa's llvmpipe on a machine with no GPU) and draws one point per
  sample into a float32 target, read back as an (M, 3) array.

Each sample is a pair (wi, wo) of unit vectors in the local frame (z = normal, as in
``usd_export.network``): wi the direction to the viewer, wo the direction to the light. The light
is fixed in world space at ``LIGHT_WORLD``; each sample gets its own rotation R with
R wo = LIGHT_WORLD, and is drawn with normal R z, tangent R x and view direction R wi (the
generated shader takes V = normalize(u_viewPosition - positionWorld) with u_viewPosition = 0, so
the vertex sits at -R wi). The directional light's radiance times the generated code's
``response`` is then ``LIGHT_INTENSITY`` f cos(theta_o); :meth:`Renderer.direct` divides it out.
:meth:`Renderer.environment` turns the light off and puts the material under a uniform white
environment (radiance 1), so the pixel is the directional albedo as that lighting path computes
it.

:func:`direct_albedo_quadrature` integrates the direct-light response over light directions
(deterministic, mixture importance in each lobe's half-vector distribution), so the same GLSL
gives the albedo under lights that the environment paths must match.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tm_core.kernels import ggx
from usd_export.network import (
    Add,
    DielectricBsdf,
    GSLobe,
    Layer,
    Leaf,
    Network,
    Node,
    OrenNayarBsdf,
    Scale,
)
from usd_export.view import ViewScale

__all__ = [
    "EXAMPLES",
    "LIGHT_INTENSITY",
    "LIGHT_WORLD",
    "THETA",
    "GLUnavailableError",
    "GeneratedShader",
    "Renderer",
    "direct_albedo",
    "direct_albedo_quadrature",
    "directions",
    "documents",
    "generate",
    "gl_context",
    "grid",
    "network_from_document",
]

#: World-space direction to the light (any unit vector; the rotations carry the samples to it).
LIGHT_WORLD = np.array([0.0, 0.0, 1.0])
#: The directional light's intensity (its colour is white).
LIGHT_INTENSITY = 2.0
ROOT = Path(__file__).resolve().parents[2]
#: The examples (examples/*.json), by name.
EXAMPLES = tuple(p.stem for p in sorted((ROOT / "examples").glob("*.json")))
#: View angles (deg) of the albedo comparisons.
THETA = np.array([0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0])
#: Output target width in pixels (samples fill rows of this many points).
WIDTH = 256
_MARK = "gl_Position = u_viewProjectionMatrix * hPositionWorld;"


class GLUnavailableError(RuntimeError):
    """No OpenGL context can be made here (the message says what failed)."""


@functools.lru_cache(maxsize=1)
def gl_context() -> Any:
    """A standalone OpenGL >= 4.0 core context through EGL (cached per process).

    Raises GLUnavailableError naming what is missing: the moderngl package, libEGL / libGL, or
    a context (no EGL device or Mesa driver).
    """
    try:
        import moderngl
    except ImportError as exc:
        raise GLUnavailableError(f"moderngl is not installed ({exc})") from exc
    # Mesa's EGL without a display server: the surfaceless platform (no X, no GPU needed).
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    # llvmpipe without LLVM's optimisation passes: half the JIT time of these shaders, and the
    # same float32 results bit for bit (measured on every material of test_glsl).
    os.environ.setdefault("GALLIVM_PERF", "nopt")
    # (moderngl's stub types each keyword setting as a dict: pass them as a mapping)
    settings: dict[str, Any] = {"backend": "egl"}
    try:
        ctx = moderngl.create_context(standalone=True, require=400, **settings)
    except Exception as exc:  # glcontext raises plain Exceptions for a missing library
        raise GLUnavailableError(f"no EGL OpenGL 4 context: {type(exc).__name__}: {exc}") from exc
    return ctx


@dataclass(frozen=True, slots=True)
class GeneratedShader:
    """What MaterialX generated for one material, split into code and values.

    ``vertex`` and ``pixel`` are the generated stages with the material's name replaced by
    ``MATERIAL`` and the initial values of the material's own uniforms (every uniform not named
    ``u_*``: the node inputs) removed; ``values`` holds those values, the authored inputs at the
    precision of the document and the rest as the generator wrote them. Drawing the stripped
    code with ``values`` set is drawing the material's own code, and materials whose networks
    have the same structure share one compiled program (Mesa's shader cache keys on the text,
    so a re-fitted export compiles nothing new).
    """

    name: str
    vertex: str
    pixel: str
    values: dict[str, Any]
    method: str


def _data_library() -> Any:
    from usd_export.materialx import data_library

    return data_library()


_UNIFORM = re.compile(r"^(uniform\s+(\w+)\s+(\w+))\s*=\s*(.+?);[ \t]*$", re.MULTILINE)


def _parse_glsl_value(kind: str, text: str) -> Any:
    """A uniform initializer of GLSL type ``kind`` as a Python value (tuple for vectors)."""
    if kind == "bool":
        return text.strip() == "true"
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    m = re.fullmatch(r"vec[234]\((.*)\)", text.strip())
    if m is None:
        raise ValueError(f"unsupported uniform initializer {kind} {text!r}")
    return tuple(float(v) for v in m.group(1).split(","))


def _strip_uniforms(source: str) -> tuple[str, dict[str, Any]]:
    values: dict[str, Any] = {}

    def repl(m: re.Match[str]) -> str:
        if m.group(3).startswith("u_"):
            return m.group(0)
        values[m.group(3)] = _parse_glsl_value(m.group(2), m.group(4))
        return m.group(1) + ";"

    return _UNIFORM.sub(repl, source), values


def _input_value(inp: Any) -> Any:
    v = inp.getValue()
    if isinstance(v, bool | int | float | str):
        return v
    return tuple(float(x) for x in v.asTuple())


def generator(method: str = "fis") -> tuple[Any, Any]:
    """MaterialX's GLSL generator and its context as the harness uses them: one directional
    light, environment ``method`` "fis" | "prefilter", no sRGB encoding of the output."""
    import MaterialX as mx
    import MaterialX.PyMaterialXGenGlsl as mx_glsl
    import MaterialX.PyMaterialXGenShader as mx_gen

    gen = mx_glsl.GlslShaderGenerator.create()
    ctx = mx_gen.GenContext(gen)
    ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    opts = ctx.getOptions()
    opts.hwSpecularEnvironmentMethod = {
        "fis": mx_gen.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_FIS,
        "prefilter": mx_gen.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_PREFILTER,
    }[method]
    opts.hwMaxActiveLightSources = 1
    opts.hwSrgbEncodeOutput = False
    nodedef = _data_library().getNodeDef("ND_directional_light")
    mx_gen.HwShaderGenerator.bindLightShader(nodedef, 1, ctx)
    return gen, ctx


def generate(doc: Any, material: str, method: str = "fis") -> GeneratedShader:
    """GLSL of ``material`` in ``doc`` with one directional light, for ``method`` "fis"|"prefilter".

    ``doc`` is a MaterialX document (the data library is attached here). The material's
    surface shader must take its ``bsdf`` from a nodegraph output (the exporter's layout).
    """
    import MaterialX.PyMaterialXGenShader as mx_gen

    doc.setDataLibrary(_data_library())
    gen, ctx = generator(method)
    node = doc.getNode(material)
    if node is None:
        raise KeyError(f"material {material!r} is not in the document")
    shader = gen.generate(material, node, ctx)
    vertex = shader.getSourceCode(mx_gen.VERTEX_STAGE)
    if vertex.count(_MARK) != 1 or "in vec3 i_position;" not in vertex:
        raise RuntimeError("the generated vertex stage is not the one this harness patches")
    vertex = vertex.replace(_MARK, "gl_Position = vec4(i_pixel, 0.0, 1.0);")
    vertex = vertex.replace("in vec3 i_position;", "in vec3 i_position;\nin vec2 i_pixel;", 1)
    pixel, values = _strip_uniforms(shader.getSourceCode(mx_gen.PIXEL_STAGE))
    for graph_node in _graph_of(doc, material).getNodes():
        for inp in graph_node.getInputs():
            if inp.hasValueString() and inp.getType() != "string":
                key = f"{graph_node.getName()}_{inp.getName()}"
                if key not in values:
                    raise RuntimeError(f"no uniform {key} in the generated code")
                values[key] = _input_value(inp)
    values = {k.replace(material, "MATERIAL"): v for k, v in values.items()}
    return GeneratedShader(material, vertex.replace(material, "MATERIAL"),
                           pixel.replace(material, "MATERIAL"), values, method)


def _graph_of(doc: Any, material: str) -> Any:
    """The nodegraph that feeds ``material``'s surface shader's ``bsdf``."""
    surf = doc.getNode(material).getInput("surfaceshader").getConnectedNode()
    out = surf.getInput("bsdf").getConnectedOutput()
    if out is None:
        raise ValueError(f"{material}: the surface's bsdf does not come from a nodegraph")
    return out.getParent()


#: Inputs a leaf may carry at a value other than the one the evaluator assumes (name -> value).
_FIXED_INPUTS: dict[str, dict[str, Any]] = {
    "generalized_schlick_bsdf": {"color82": (1.0, 1.0, 1.0), "thinfilm_thickness": 0.0},
    "dielectric_bsdf": {"tint": (1.0, 1.0, 1.0), "scatter_mode": "R", "thinfilm_thickness": 0.0,
                        "retroreflective": False},
    "oren_nayar_diffuse_bsdf": {"energy_compensation": False},
}


def _leaf(node: Any, material: str) -> Leaf:
    """One leaf node as the evaluator's dataclass (MaterialX defaults for absent inputs)."""
    cat = node.getCategory()
    nodedef = _data_library().getNodeDef(f"ND_{cat}")
    if cat not in _FIXED_INPUTS or nodedef is None:
        raise ValueError(f"{material}: node {node.getName()} ({cat}) is not read here")
    val = {i.getName(): _input_value(i) for i in nodedef.getInputs() if i.hasValueString()}
    val.update({i.getName(): _input_value(i) for i in node.getInputs() if i.hasValueString()})
    for name, want in _FIXED_INPUTS[cat].items():
        if name in val and val[name] != want:
            raise ValueError(f"{material}: {node.getName()} has {name} = {val[name]!r}")
    if cat == "oren_nayar_diffuse_bsdf":
        return OrenNayarBsdf(tuple(val["color"]), float(val["roughness"]), float(val["weight"]))
    curve = _roughness_curve(node, material) if cat == "generalized_schlick_bsdf" else None
    rough = val["roughness"] if curve is None else (float(curve.at(1.0)[0]),) * 2
    if rough[0] != rough[1]:
        raise ValueError(f"{material}: {node.getName()} is anisotropic")
    if cat == "dielectric_bsdf":
        return DielectricBsdf(float(val["ior"]), float(rough[0]), float(val["weight"]))
    return GSLobe(tuple(val["color0"]), tuple(val["color90"]), float(val["exponent"]),
                  float(rough[0]), bool(val.get("retroreflective", False)), float(val["weight"]),
                  curve)


def _roughness_curve(node: Any, material: str) -> ViewScale | None:
    """A lobe's roughness curve of N.V (``usd_export.material.roughness_nodes``: combine2 of
    clamp(g, 0, 1) twice), or None for a constant roughness."""
    inp = node.getInput("roughness")
    if inp is None or inp.getConnectedNode() is None:
        return None
    both = _link(node, "roughness", "combine2", material)
    low = _link(both, "in1", "clamp", material)
    if (both.getInput("in2").getNodeName() != low.getName()
            or (_constant(low, "low", material), _constant(low, "high", material)) != (0.0, 1.0)):
        raise ValueError(f"{material}: {node.getName()}'s roughness is not (clamp(g, 0, 1),) * 2")
    return _view_scale(_link(low, "in", "add", material), material, False)


def _link(node: Any, name: str, category: str, material: str) -> Any:
    """The node connected to input ``name`` of ``node``; ValueError unless of ``category``."""
    up = node.getInput(name).getConnectedNode() if node.getInput(name) is not None else None
    if up is None or up.getCategory() != category:
        raise ValueError(f"{material}: {node.getName()}.{name} is not a {category} node")
    return up


def _constant(node: Any, name: str, material: str) -> Any:
    inp = node.getInput(name)
    if inp is None or not inp.hasValueString():
        raise ValueError(f"{material}: {node.getName()}.{name} is not a constant")
    return _input_value(inp)


def _view_scale(node: Any, material: str, above_one: bool) -> ViewScale:
    """The view scale whose colour is computed by ``node`` (the written form of
    ``usd_export.material.view_nodes``, read by structure, not by names); ValueError for any
    other graph). A float curve (a roughness's) is read as grey."""

    def _colour(v: Any) -> tuple[float, ...]:
        return (float(v),) * 3 if isinstance(v, float) else tuple(v)

    terms = []
    while True:
        if node.getCategory() != "add":
            raise ValueError(f"{material}: {node.getName()} is not an add of the view scale")
        term = node.getInput("in2").getConnectedNode()
        if term is None:    # view_sum0 = add(multiply(-c1, d), c0)
            c0 = _colour(_constant(node, "in2", material))
            lin = _link(node, "in1", "multiply", material)
            c1 = tuple(-v for v in _colour(_constant(lin, "in1", material)))
            d = _link(lin, "in2", "clamp", material)
            break
        hinge = _link(term, "in2", "max", material)
        knot = _link(hinge, "in1", "add", material)
        if _constant(hinge, "in2", material) != 0.0:
            raise ValueError(f"{material}: {hinge.getName()} is not max(x, 0)")
        terms.append((float(_constant(knot, "in2", material)),
                      _colour(_constant(term, "in1", material))))
        node = _link(node, "in1", "add", material)
    if (_constant(d, "low", material), _constant(d, "high", material)) != (-1.0, 0.0):
        raise ValueError(f"{material}: {d.getName()} is not clamp(x, -1, 0)")
    dot = _link(d, "in", "dotproduct", material)
    for name, category in (("in1", "normal"), ("in2", "viewdirection")):
        if _constant(_link(dot, name, category, material), "space", material) != "world":
            raise ValueError(f"{material}: the view scale's {category} is not in world space")
    terms.reverse()
    return ViewScale(tuple(x for x, _ in terms), c0, c1, tuple(b for _, b in terms), above_one)


def _scale_parts(node: Any, material: str) -> tuple[Any, Any, bool] | None:
    """(the BSDF, the node computing g, above one) if ``node`` is a view scale's product
    ``add(multiply(bsdf, clamp(g, 0, 1)), multiply(bsdf, clamp(g - 1, 0, 1)))`` (above one) or
    ``multiply(bsdf, clamp(g, 0, 1))``, else None."""
    if node.getCategory() == "multiply" and node.getType() == "BSDF":
        return (node.getInput("in1").getConnectedNode(),
                _link(_link(node, "in2", "clamp", material), "in", "add", material), False)
    if node.getCategory() != "add" or node.getType() != "BSDF":
        return None
    low = node.getInput("in1").getConnectedNode()
    if low is None or low.getCategory() != "multiply":
        return None
    high = _link(node, "in2", "multiply", material)
    bsdf = low.getInput("in1").getConnectedNode()
    g = _link(_link(low, "in2", "clamp", material), "in", "add", material)
    excess = _link(_link(high, "in2", "clamp", material), "in", "subtract", material)
    if (high.getInput("in1").getNodeName() != bsdf.getName()
            or _link(excess, "in1", "add", material).getName() != g.getName()
            or _constant(excess, "in2", material) != 1.0):
        raise ValueError(f"{material}: {node.getName()} is not a view scale's product")
    return bsdf, g, True


def network_from_document(doc: Any, material: str) -> Network:
    """The network of ``material`` as the document holds it (values at the file's precision).

    Reads ``layer`` (top, base), ``add`` (a chain of them becomes one :class:`Add`, parts in
    order), the leaves ``generalized_schlick_bsdf``, ``dielectric_bsdf`` and
    ``oren_nayar_diffuse_bsdf``, and view scales (:class:`usd_export.network.Scale`, read by
    :func:`_scale_parts` and :func:`_view_scale`); any other node, or an input at a value the
    evaluator does not model (color82, tint, thin film, Oren-Nayar energy compensation...),
    raises ValueError.
    """
    doc.setDataLibrary(_data_library())
    out = _graph_of(doc, material).getOutputs()[0]

    def walk(node: Any) -> Node:
        cat = node.getCategory()
        if cat == "layer":
            return Layer(walk(node.getInput("top").getConnectedNode()),
                         walk(node.getInput("base").getConnectedNode()))
        scale = _scale_parts(node, material)
        if scale is not None:
            return Scale(walk(scale[0]), _view_scale(scale[1], material, scale[2]))
        if cat == "add":
            parts: list[Node] = []
            for name in ("in1", "in2"):
                sub = walk(node.getInput(name).getConnectedNode())
                parts.extend(sub.parts if isinstance(sub, Add) else (sub,))
            return Add(tuple(parts))
        return _leaf(node, material)

    return Network(walk(out.getConnectedNode()))


@functools.lru_cache(maxsize=16)
def _program(vertex: str, pixel: str) -> Any:
    """The compiled program of one (stripped) pair of stages, shared by materials."""
    return gl_context().program(vertex_shader=vertex, fragment_shader=pixel)


@functools.lru_cache(maxsize=1)
def _white_environment() -> Any:
    """A uniform white latitude-longitude map (radiance 1 in every direction)."""
    white = np.ones((4, 8, 4), dtype="f4")
    return gl_context().texture((8, 4), 4, white.tobytes(), dtype="f4")


def _rotations_to(wo: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations R with R wo = target (Rodrigues about wo x target), wo.z > -1."""
    axis = np.cross(wo, target)
    s = np.linalg.norm(axis, axis=-1)
    c = wo @ target
    k = np.divide(axis, s[:, None], out=np.zeros_like(axis), where=s[:, None] > 1e-12)
    kx = np.zeros(wo.shape[:1] + (3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx -= np.transpose(kx, (0, 2, 1))
    eye = np.broadcast_to(np.eye(3), kx.shape)
    return eye + s[:, None, None] * kx + (1.0 - c)[:, None, None] * (kx @ kx)


class Renderer:
    """One compiled material: draws (wi, wo) samples and reads back float32 RGB."""

    def __init__(self, shader: GeneratedShader) -> None:
        self.ctx = gl_context()
        self.shader = shader
        self.prog = _program(shader.vertex, shader.pixel)
        self.env = _white_environment()

    def _set(self, name: str, value: Any) -> None:
        if name in self.prog:
            self.prog[name].value = value

    def _bind(self) -> None:
        """The material's values and the scene's: one white directional light, white sky."""
        for name, value in self.shader.values.items():
            self._set(name, value)
        self._set("u_envRadiance", 0)
        self._set("u_envIrradiance", 1)
        self._set("u_envRadianceMips", 1)
        self._set("u_viewPosition", (0.0, 0.0, 0.0))
        self._set("u_lightData[0].type", 1)
        self._set("u_lightData[0].direction", tuple(-LIGHT_WORLD))
        self._set("u_lightData[0].color", (1.0, 1.0, 1.0))
        self._set("u_lightData[0].intensity", LIGHT_INTENSITY)

    def _draw(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi = np.asarray(wi, dtype=float).reshape(-1, 3)
        wo = np.asarray(wo, dtype=float).reshape(-1, 3)
        wi, wo = np.broadcast_arrays(wi, wo)
        m = wi.shape[0]
        rot = _rotations_to(wo, LIGHT_WORLD)
        normal = rot[:, :, 2]
        tangent = rot[:, :, 0]
        position = -np.einsum("mij,mj->mi", rot, wi)
        rows = -(-m // WIDTH)
        idx = np.arange(m)
        pixel = np.stack([(2.0 * (idx % WIDTH) + 1.0) / WIDTH - 1.0,
                          (2.0 * (idx // WIDTH) + 1.0) / rows - 1.0], axis=-1)
        attrs = np.concatenate([position, normal, tangent, pixel], axis=-1).astype("f4")
        names = [n for n in ("i_position", "i_normal", "i_tangent", "i_pixel") if n in self.prog]
        fmt = " ".join("3f" if n != "i_pixel" else "2f" for n in names)
        cols = {"i_position": slice(0, 3), "i_normal": slice(3, 6), "i_tangent": slice(6, 9),
                "i_pixel": slice(9, 11)}
        data = np.concatenate([attrs[:, cols[n]] for n in names], axis=-1)
        vbo = self.ctx.buffer(np.ascontiguousarray(data).tobytes())
        vao = self.ctx.vertex_array(self.prog, [(vbo, fmt, *names)])
        target = self.ctx.texture((WIDTH, rows), 4, dtype="f4")
        fbo = self.ctx.framebuffer(color_attachments=[target])
        try:
            fbo.use()
            self.ctx.viewport = (0, 0, WIDTH, rows)
            fbo.clear(0.0, 0.0, 0.0, 0.0)
            self.env.use(0)
            self.env.use(1)
            vao.render(mode=self.ctx.POINTS)
            raw = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype="f4")
        finally:
            for obj in (vao, vbo, fbo, target):
                obj.release()
        out = raw.reshape(rows * WIDTH, 4)[:m]
        if not np.all(out[:, 3] == 1.0):
            raise RuntimeError("some samples were not drawn (alpha != 1 in the target)")
        return out[:, :3].astype(float)

    def direct(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """f cos(theta_o) (M, 3) under the directional light alone (environment off)."""
        self._bind()
        self._set("u_numActiveLightSources", 1)
        self._set("u_envRadianceSamples", 0)
        self._set("u_envLightIntensity", 0.0)
        return self._draw(wi, wo) / LIGHT_INTENSITY

    def environment(self, wi: np.ndarray, samples: int = 1024) -> np.ndarray:
        """Radiance (M, 3) towards wi under a uniform white environment (no light): the albedo.

        ``samples`` is FIS's ``u_envRadianceSamples`` (ignored by the prefilter method).
        """
        self._bind()
        self._set("u_numActiveLightSources", 0)
        self._set("u_envRadianceSamples", int(samples))
        self._set("u_envLightIntensity", 1.0)
        wi = np.asarray(wi, dtype=float).reshape(-1, 3)
        return self._draw(wi, np.broadcast_to(np.array([0.0, 0.0, 1.0]), wi.shape))


def directions(theta_deg: Sequence[float] | np.ndarray, phi_deg: Sequence[float] | np.ndarray
               ) -> np.ndarray:
    """Unit vectors (..., 3) from polar and azimuth angles in degrees (broadcast)."""
    t = np.radians(np.asarray(theta_deg, dtype=float))
    p = np.radians(np.asarray(phi_deg, dtype=float))
    t, p = np.broadcast_arrays(t, p)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def direct_albedo_quadrature(net: Network, wi: np.ndarray, n_u: int = 48, n_phi: int = 64
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Light directions and weights that integrate f cos over the hemisphere for each view.

    One proposal per leaf: for a microfacet leaf (alpha, retroreflective or not), light
    directions L = reflect(-V_k, H) with H distributed as GGX's D(H) cos(theta_h)
    (tan^2 theta_h = alpha^2 u / (1 - u), Gauss-Legendre in u, midpoints in phi; V_k the view,
    mirrored for a retroreflective lobe), density D(H) cos(theta_h) / (4 V_k.H); for a diffuse
    leaf, cosine-distributed L (cos^2 theta = u), density cos(theta) / pi. Each node of
    proposal k gets its grid weight (summing to 1 per proposal) over sum_j p_j(L), the balance
    heuristic: sum_q w_q f(L_q) -> integral f dL with an integrand that stays smooth on each
    proposal's grid. Nodes outside the reflection map or below the horizon get weight 0.

    Returns (wi_rep (M, Q, 3), wo (M, Q, 3), w (M, Q)) for wi (M, 3).
    """
    wi = np.asarray(wi, dtype=float).reshape(-1, 3)
    # (the proposals' roughness: floored like ggx.ndf, which gives its density)
    props = [(None, False) if isinstance(lf, OrenNayarBsdf)
             else (float(np.clip(lf.alpha, ggx.ALPHA_MIN, 1.0)),
                   isinstance(lf, GSLobe) and lf.retro) for lf in net.leaves]
    props = list(dict.fromkeys(props))      # one proposal per distinct (alpha, retro)
    flip = np.array([-1.0, -1.0, 1.0])
    x, wu = np.polynomial.legendre.leggauss(n_u)
    u, wu = 0.5 * (x + 1.0), 0.5 * wu
    phi = 2.0 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    uu, pp = np.meshgrid(u, phi, indexing="ij")
    uu, pp = uu.reshape(-1), pp.reshape(-1)
    wgrid = np.repeat(wu, n_phi) / n_phi                                        # (G,)
    ls: list[np.ndarray] = []
    ok: list[np.ndarray] = []
    for alpha, retro in props:
        if alpha is None:
            st = np.sqrt(1.0 - uu)
            lo = np.stack([st * np.cos(pp), st * np.sin(pp), np.sqrt(uu)], axis=-1)
            ls.append(np.broadcast_to(lo, (wi.shape[0],) + lo.shape))
            ok.append(np.ones((wi.shape[0], lo.shape[0]), dtype=bool))
            continue
        th = np.arctan(alpha * np.sqrt(uu / (1.0 - uu)))
        h = np.stack([np.sin(th) * np.cos(pp), np.sin(th) * np.sin(pp), np.cos(th)], axis=-1)
        v = wi * flip if retro else wi                                          # (M, 3)
        vh = v @ h.T                                                            # (M, G)
        ls.append(2.0 * vh[..., None] * h[None] - v[:, None, :])                # (M, G, 3)
        ok.append(vh > 0.0)
    wo = np.concatenate(ls, axis=1)                                             # (M, K G, 3)
    valid = np.concatenate(ok, axis=1) & (wo[..., 2] > 0.0)
    dens = np.zeros(wo.shape[:2])
    for alpha, retro in props:
        if alpha is None:
            dens += np.maximum(wo[..., 2], 0.0) / np.pi
            continue
        v = (wi * flip if retro else wi)[:, None, :]
        h = v + wo
        h /= np.linalg.norm(h, axis=-1, keepdims=True)
        vh = np.maximum(np.sum(v * h, axis=-1), 1e-12)
        dens += ggx.ndf(h[..., 2], alpha) * np.maximum(h[..., 2], 0.0) / (4.0 * vh)
    w = np.where(valid, np.tile(wgrid, len(props))[None, :] / np.maximum(dens, 1e-300), 0.0)
    return np.broadcast_to(wi[:, None, :], wo.shape), wo, w


def documents(extra: Mapping[str, Network] | None = None, materialx: str = "1.39.5"
              ) -> dict[str, Any]:
    """name -> MaterialX document holding that material: every example's default export
    (``usd_export.convert``, format mtlx, one document for all) and one document per ``extra``
    network (``usd_export.materialx.to_mtlx_bytes`` for MaterialX ``materialx``)."""
    import MaterialX as mx

    import usd_export
    from service.schema import parse_stack
    from usd_export.materialx import to_mtlx_bytes

    stacks = [parse_stack((ROOT / "examples" / f"{n}.json").read_bytes()) for n in EXAMPLES]
    res = usd_export.convert(stacks, "mtlx")
    if [m.name for m in res.materials] != list(EXAMPLES):
        raise RuntimeError("the exported material names are not the examples' names")
    doc = mx.createDocument()
    mx.readFromXmlString(doc, res.data.decode("utf-8"))
    out: dict[str, Any] = dict.fromkeys(EXAMPLES, doc)
    for name, net in (extra or {}).items():
        sdoc = mx.createDocument()
        mx.readFromXmlString(sdoc, to_mtlx_bytes([(name, net, "")], materialx=materialx)
                             .decode("utf-8"))
        out[name] = sdoc
    return out


def grid() -> tuple[np.ndarray, np.ndarray]:
    """(view, light) pairs (M, 3) each: 7 x 7 polar angles 0-85 deg at 6 relative azimuths
    (in-plane on both sides, off-plane), plus 256 pseudo-random pairs up to 85 deg (seeded)."""
    th = np.array([0.0, 10.0, 25.0, 40.0, 55.0, 70.0, 85.0])
    tv, tl, ph = np.meshgrid(th, th, [0.0, 30.0, 90.0, 150.0, 180.0, 250.0], indexing="ij")
    rng = np.random.default_rng(11)
    rv, rl = (np.degrees(np.arccos(rng.uniform(np.cos(np.radians(85.0)), 1.0, 256)))
              for _ in range(2))
    rp = rng.uniform(0.0, 360.0, 256)
    wi = directions(np.concatenate([tv.ravel(), rv]), np.zeros(tv.size + 256))
    wo = directions(np.concatenate([tl.ravel(), rl]), np.concatenate([ph.ravel(), rp]))
    return wi, wo


_DIRECT_ALBEDO: dict[tuple[int, str], np.ndarray] = {}


def direct_albedo(doc: Any, name: str) -> np.ndarray:
    """Albedo (T, 3) at THETA under the directional light, from the generated GLSL integrated
    over light directions (:func:`direct_albedo_quadrature`, 48 x 64 nodes per lobe: within
    5e-4 of 128 x 256). Computed once per document and material in a process."""
    key = (id(doc), name)
    if key not in _DIRECT_ALBEDO:
        net = network_from_document(doc, name)
        wi, wo, w = direct_albedo_quadrature(net, directions(THETA, 0.0 * THETA))
        f = Renderer(generate(doc, name, "fis")).direct(wi.reshape(-1, 3), wo.reshape(-1, 3))
        _DIRECT_ALBEDO[key] = (f.reshape(wi.shape) * w[..., None]).sum(axis=1)
    return _DIRECT_ALBEDO[key]
