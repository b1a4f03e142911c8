"""Run an exported ``.mtlx`` document through other MaterialX releases, each in its own venv.

The project pins one MaterialX (pyproject.toml); users' DCCs and renderers ship others. For each
release in :data:`VERSIONS`, :func:`venv_python` keeps a virtual environment with only that
``materialx`` wheel under ``.venv/mtlx-<version>/`` (made on first use with ``python -m venv``
and ``pip install materialx==<version>``; a stamp file marks a finished install, so an
interrupted one is redone). :func:`check` runs :data:`PROBE` there on documents and returns what
that release says of each: whether it reads it, ``validate()`` against the release's own data
library, and, per material, whether its GLSL, OSL and MDL generators produce code (or the
error text).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PROBE", "VERSIONS", "Report", "check", "venv_python"]

ROOT = Path(__file__).resolve().parents[2]
VERSIONS = ("1.38.10", "1.39.0", "1.39.4", "1.39.5")
GENERATORS = ("glsl", "osl", "mdl")

#: Runs inside the release's venv: {name: document text} as JSON on stdin, a JSON report per
#: document on stdout (pixel stage only: GLSL, OSL and MDL put the BSDF there). Written for
#: every release in VERSIONS (1.38 has no ``setDataLibrary``: the library is imported instead).
PROBE = r'''
import json, sys
import MaterialX as mx
from MaterialX import PyMaterialXGenShader as gen
from MaterialX import PyMaterialXGenGlsl, PyMaterialXGenOsl, PyMaterialXGenMdl

lib = mx.createDocument()
mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
gens = {"glsl": PyMaterialXGenGlsl.GlslShaderGenerator, "osl": PyMaterialXGenOsl.OslShaderGenerator,
        "mdl": PyMaterialXGenMdl.MdlShaderGenerator}
out = {"version": mx.getVersionString(), "documents": {}}
for name, text in json.load(sys.stdin).items():
    rep = {"read": "", "valid": False, "message": "", "materials": {}}
    doc = mx.createDocument()
    try:
        mx.readFromXmlString(doc, text)
    except Exception as exc:
        rep["read"] = f"{type(exc).__name__}: {exc}"
    if hasattr(doc, "setDataLibrary"):
        doc.setDataLibrary(lib)
    else:  # 1.38: the library is copied into the document
        doc.importLibrary(lib)
    ok, msg = doc.validate()
    rep["valid"], rep["message"] = bool(ok), str(msg)
    for node in doc.getMaterialNodes():
        res = {}
        for key, cls in gens.items():
            g = cls.create()
            ctx = gen.GenContext(g)
            ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
            try:
                code = g.generate(node.getName(), node, ctx).getSourceCode(gen.PIXEL_STAGE)
                res[key] = "" if code else "empty code"
            except Exception as exc:
                res[key] = f"{type(exc).__name__}: {exc}"
        rep["materials"][node.getName()] = res
    out["documents"][name] = rep
print(json.dumps(out))
'''


@dataclass(frozen=True, slots=True)
class Report:
    """What one MaterialX release says about one document."""

    version: str
    read_error: str                       # "" when the document was read
    valid: bool
    message: str                          # validate()'s message
    generated: dict[str, dict[str, str]]  # material -> generator -> "" or the error text

    def failures(self) -> list[str]:
        """Every problem as one line (empty when the release takes the document whole)."""
        out = [f"read: {self.read_error}"] if self.read_error else []
        if not self.valid:
            out.append(f"validate: {self.message.strip()}")
        out += [f"{m} {g}: {e}" for m, gens in self.generated.items() for g, e in gens.items()
                if e]
        return out


def venv_python(version: str, root: Path = ROOT) -> Path:
    """The Python of ``.venv/mtlx-<version>`` (created and filled on first use)."""
    env = root / ".venv" / f"mtlx-{version}"
    py = env / "bin" / "python"
    stamp = env / ".installed"
    if not stamp.exists():
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(env)], check=True,
                       capture_output=True)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        f"materialx=={version}"], check=True, capture_output=True)
        stamp.write_text(version + "\n")
    return py


def check(version: str, documents: dict[str, bytes], timeout: float = 120.0
          ) -> dict[str, Report]:
    """Run :data:`PROBE` on ``documents`` (name -> ``.mtlx`` bytes) in ``version``'s venv."""
    payload = json.dumps({k: v.decode("utf-8") for k, v in documents.items()}).encode()
    proc = subprocess.run([str(venv_python(version)), "-c", PROBE], input=payload,
                          capture_output=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"MaterialX {version} probe failed:\n{proc.stderr.decode()}")
    data = json.loads(proc.stdout)
    if data["version"] != version:
        raise RuntimeError(f"the venv for {version} runs MaterialX {data['version']}")
    return {name: Report(version, r["read"], r["valid"], r["message"], r["materials"])
            for name, r in data["documents"].items()}
