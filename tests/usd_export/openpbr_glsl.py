"""MaterialX's generated GLSL of an ``open_pbr_surface`` for the headless harness.

``tests/usd_export/glsl_harness.generate`` reads the uniform values from the nodegraph that feeds
a ``surface`` node's ``bsdf``; an ``open_pbr_surface`` is the surface shader itself and has no
such graph, so :func:`glsl_shader` generates the code the same way (one directional light, no
sRGB encoding, the environment method asked for) and keeps the uniforms' initializers, which
hold the material's values.
"""

from __future__ import annotations

from typing import Any

from tests.usd_export import glsl_harness as gh

__all__ = ["glsl_shader"]

_MARK = "gl_Position = u_viewProjectionMatrix * hPositionWorld;"


def glsl_shader(text: str, material: str, method: str = "fis") -> gh.GeneratedShader:
    """The harness's shader of ``material`` in the ``.mtlx`` ``text`` ("fis" or "prefilter")."""
    import MaterialX as mx
    import MaterialX.PyMaterialXGenShader as mx_gen

    from usd_export.materialx import data_library

    doc: Any = mx.createDocument()
    mx.readFromXmlString(doc, text)
    doc.setDataLibrary(data_library())
    gen, ctx = gh.generator(method)
    shader = gen.generate(material, doc.getNode(material), ctx)
    vertex = shader.getSourceCode(mx_gen.VERTEX_STAGE)
    if vertex.count(_MARK) != 1 or "in vec3 i_position;" not in vertex:
        raise RuntimeError("the generated vertex stage is not the one the harness patches")
    vertex = vertex.replace(_MARK, "gl_Position = vec4(i_pixel, 0.0, 1.0);").replace(
        "in vec3 i_position;", "in vec3 i_position;\nin vec2 i_pixel;", 1)
    return gh.GeneratedShader(material, vertex, shader.getSourceCode(mx_gen.PIXEL_STAGE), {},
                              method)
