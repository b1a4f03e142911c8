"""Run an exported ``.mtlx`` document through other MaterialX releases, each in its own venv.

The project pins one MaterialX (pyproject.toml); users' DCCs and renderers ship others. For each
release in :data:`VERSIONS`, :func:`venv_python` keeps a virtual environment with only that
``materialx`` wheel under ``.venv/mtlx-<version>/`` (made on first use with ``python -m venv``
and ``pip install materialx==<version>`` from the registry, each step bounded by
``INSTALL_TIMEOUT``; a stamp file naming the requirement marks a finished install, so an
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

__all__ = ["INSTALL_TIMEOUT", "PROBE", "USDEX", "USD_PROBE", "VERSIONS", "Report", "check",
           "declared", "usd_probe", "usdex_python", "venv_python"]

ROOT = Path(__file__).resolve().parents[2]
VERSIONS = ("1.38.10", "1.39.0", "1.39.4", "1.39.5")
GENERATORS = ("glsl", "osl", "mdl")

#: Runs inside the release's venv: {"documents": {name: document text}, "declares": [[nodedef,
#: input], ...]} as JSON on stdin; on stdout a JSON report per document (pixel stage only: GLSL,
#: OSL and MDL put the BSDF there) and, per pair, whether the release's data library declares
#: that input. Written for every release in VERSIONS (1.38 has no ``setDataLibrary``: the
#: library is imported instead).
PROBE = r'''
import json, sys
import MaterialX as mx
from MaterialX import PyMaterialXGenShader as gen
from MaterialX import PyMaterialXGenGlsl, PyMaterialXGenOsl, PyMaterialXGenMdl

lib = mx.createDocument()
mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
gens = {"glsl": PyMaterialXGenGlsl.GlslShaderGenerator, "osl": PyMaterialXGenOsl.OslShaderGenerator,
        "mdl": PyMaterialXGenMdl.MdlShaderGenerator}
req = json.load(sys.stdin)
out = {"version": mx.getVersionString(), "documents": {},
       "declares": [bool(lib.getNodeDef(nd) is not None
                         and lib.getNodeDef(nd).getActiveInput(inp) is not None)
                    for nd, inp in req["declares"]]}
for name, text in req["documents"].items():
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


#: Seconds one ``pip install`` of a side venv may take (a wheel of 40-60 MB from the registry).
INSTALL_TIMEOUT = 120.0


def _make_venv(env: Path, requirement: str) -> Path:
    """``env`` with only ``requirement`` installed (redone unless its stamp says it is done)."""
    py = env / "bin" / "python"
    stamp = env / ".installed"
    if not stamp.exists() or stamp.read_text().strip() != requirement:
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(env)], check=True,
                       capture_output=True, timeout=INSTALL_TIMEOUT)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        requirement], check=True, capture_output=True, timeout=INSTALL_TIMEOUT)
        stamp.write_text(requirement + "\n")
    return py


def venv_python(version: str, root: Path = ROOT) -> Path:
    """The Python of ``.venv/mtlx-<version>`` (created and filled on first use)."""
    return _make_venv(root / ".venv" / f"mtlx-{version}", f"materialx=={version}")


def check(version: str, documents: dict[str, bytes], timeout: float = 120.0
          ) -> dict[str, Report]:
    """Run :data:`PROBE` on ``documents`` (name -> ``.mtlx`` bytes) in ``version``'s venv."""
    return _run(version, documents, timeout, [])[0]


def declared(version: str, pairs: list[tuple[str, str]], timeout: float = 120.0) -> list[bool]:
    """Whether ``version``'s data library declares each (nodedef, input) of ``pairs``."""
    return _run(version, {}, timeout, pairs)[1]


def _run(version: str, documents: dict[str, bytes], timeout: float,
         declares: list[tuple[str, str]]) -> tuple[dict[str, Report], list[bool]]:
    payload = json.dumps({"documents": {k: v.decode("utf-8") for k, v in documents.items()},
                          "declares": [list(p) for p in declares]}).encode()
    proc = subprocess.run([str(venv_python(version)), "-c", PROBE], input=payload,
                          capture_output=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"MaterialX {version} probe failed:\n{proc.stderr.decode()}")
    data = json.loads(proc.stdout)
    if data["version"] != version:
        raise RuntimeError(f"the venv for {version} runs MaterialX {data['version']}")
    reports = {name: Report(version, r["read"], r["valid"], r["message"], r["materials"])
               for name, r in data["documents"].items()}
    return reports, [bool(x) for x in data["declares"]]


# -- USD's own MaterialX support (usdMtlx), which the pip package usd-core lacks --------------

#: A USD build with usdMtlx, from the registry (its own ``pxr``; MaterialX 1.39.5 core inside,
#: without pbrlib: the probe points it at the pinned MaterialX's libraries).
USDEX = "usd-exchange==3.0.1"

#: Runs in the usd-exchange venv: {"mtlx": [paths], "usd": [paths]} on stdin. For each .mtlx:
#: USD's MaterialX file format opens it (usdMtlx: the network as USD shaders); for each USD
#: file: every validator's errors (with usdMtlx's shader registry, the ND_* ids are known) and
#: the resolved path of every asset input. One JSON report on stdout.
USD_PROBE = r'''
import json, sys
from pxr import Sdf, Usd, UsdShade, UsdValidation

def shaders(stage):
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdShade.Shader):
            continue
        sh = UsdShade.Shader(prim)
        assets = {}
        for i in sh.GetInputs():
            v = i.Get()
            if isinstance(v, Sdf.AssetPath):
                assets[i.GetBaseName()] = [v.path, v.resolvedPath]
        out.append({"path": str(prim.GetPath()), "id": sh.GetIdAttr().Get() or "",
                    "assets": assets})
    return out

req = json.load(sys.stdin)
rep = {"mtlx": {}, "usd": {}}
for p in req["mtlx"]:
    stage = Usd.Stage.Open(p)
    rep["mtlx"][p] = {"shaders": shaders(stage),
                      "materials": [str(x.GetPath()) for x in stage.Traverse()
                                    if x.IsA(UsdShade.Material)]}
vals = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
for p in req["usd"]:
    stage = Usd.Stage.Open(p)
    errs = UsdValidation.ValidationContext(vals).Validate(stage)
    rep["usd"][p] = {"errors": [[e.GetName(), e.GetMessage()] for e in errs],
                     "shaders": shaders(stage)}
print(json.dumps(rep))
'''


def usdex_python(root: Path = ROOT) -> Path:
    """The Python of ``.venv/usdex`` (usd-exchange, made on first use like the MaterialX ones)."""
    return _make_venv(root / ".venv" / "usdex", USDEX)


def usd_probe(mtlx: list[Path], usd: list[Path], timeout: float = 120.0) -> dict:
    """Run :data:`USD_PROBE` on the files (absolute paths) in the usd-exchange venv."""
    import os

    import MaterialX

    env = dict(os.environ)
    env["PXR_MTLX_STDLIB_SEARCH_PATHS"] = str(Path(MaterialX.__file__).parent / "libraries")
    payload = json.dumps({"mtlx": [str(p) for p in mtlx], "usd": [str(p) for p in usd]})
    proc = subprocess.run([str(usdex_python()), "-c", USD_PROBE], input=payload.encode(),
                          capture_output=True, timeout=timeout, check=False, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"usd-exchange probe failed:\n{proc.stderr.decode()}")
    return dict(json.loads(proc.stdout))
