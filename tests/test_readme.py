"""The README runs as written: every ``sh`` and ``python`` code block, in a new shell.

Each block runs in a fresh temporary folder that holds the repository's ``examples``, ``scripts``,
``benchmarks`` and ``.venv`` (as links), with ``.venv/bin`` first on PATH, as after the README's
``source .venv/bin/activate``: outputs the README's commands write land there, not in the tree.

* A ``python`` block runs as a script and must exit 0 (its asserts are checked with it).
* An ``sh`` block runs under ``bash -e`` and must exit 0, unless it is a transcript: lines that
  start with ``$ `` are commands (indented lines continue them), and the lines after a command up
  to the next ``$ `` are its expected output (stdout and stderr). Expected output matches when
  its text is equal, ``...`` stands for any text, and each number in it equals the printed number
  rounded to the digits the README shows.
* Comments of the form ``# {json}`` or ``# -> text`` after a command are what it prints: the
  command's output must match them the same way (the ``#`` and the arrow removed).
* An HTML comment ``<!-- readme-test: skip: REASON -->`` on the line before a block skips it with
  that reason (a server in the foreground, a multi-minute run covered by a named test);
  ``<!-- readme-test: server -->`` runs it with a ``layertm serve`` on 127.0.0.1:8000.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LINKED = ("examples", "scripts", "benchmarks", ".venv", "docs")
#: Seconds one block may take.
TIMEOUT = 300
MARKER = re.compile(r"<!--\s*readme-test:\s*(?P<kind>skip|server)(?::\s*(?P<why>.*?))?\s*-->")
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
PORT = 8000


@dataclass(frozen=True)
class Block:
    line: int  # the line of the opening fence
    lang: str
    text: str
    marker: str  # "", "skip" or "server"
    why: str

    @property
    def id(self) -> str:
        return f"README.md:{self.line}"


def blocks(path: Path = README) -> list[Block]:
    """The ``sh`` and ``python`` blocks of ``path``, with their markers."""
    out: list[Block] = []
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        fence = re.match(r"^```(\w*)\s*$", lines[i])
        if not fence:
            i += 1
            continue
        start, lang = i, fence.group(1)
        j = i + 1
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        prev = next((lines[k] for k in range(start - 1, -1, -1) if lines[k].strip()), "")
        m = MARKER.search(prev)
        if lang in ("sh", "python"):
            out.append(Block(start + 1, lang, "\n".join(lines[start + 1 : j]) + "\n",
                             m.group("kind") if m else "", (m.group("why") or "") if m else ""))
        i = j + 1
    return out


# ------------------------------------------------------------------------------------------------
# Matching printed output against what the README shows
# ------------------------------------------------------------------------------------------------
def _pattern(expected: str) -> re.Pattern[str]:
    parts: list[str] = []
    for piece in re.split(r"(\.\.\.|" + NUMBER.pattern + ")", expected.strip()):
        if piece == "...":
            parts.append(r".*?")
        elif piece and NUMBER.fullmatch(piece):
            parts.append(r"(" + NUMBER.pattern + r")")
        else:
            parts.append(r"\s+".join(re.escape(w) for w in piece.split()) if piece.strip()
                         else (r"\s*" if piece else ""))
    return re.compile(r"\s*".join(p for p in parts if p), re.DOTALL | re.IGNORECASE)


def _digits(shown: str) -> int:
    mantissa = shown.lower().split("e")[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def matches(expected: str, actual: str) -> bool:
    """True if ``actual`` contains ``expected`` with ``...`` as a wildcard and numbers rounded."""
    shown = [n for n in re.split(r"(\.\.\.|" + NUMBER.pattern + ")", expected.strip())
             if n and NUMBER.fullmatch(n)]
    for m in _pattern(expected).finditer(actual):
        if all(_same_number(s, p) for s, p in zip(shown, m.groups(), strict=True)):
            return True
    return False


def _same_number(shown: str, printed: str) -> bool:
    d = _digits(shown)
    if "e" in shown.lower():
        return f"{float(printed):.{d}e}" == f"{float(shown):.{d}e}"
    return round(float(printed), d) == round(float(shown), d)


def test_matching_rules() -> None:
    assert matches("albedo [0.851, 0.449]", "albedo [0.85123, 0.44851]")
    assert not matches("albedo [0.851, 0.449]", "albedo [0.852, 0.449]")
    assert matches('{"a": [1, ...], "b": 2}', '{"a": [1, 5, 6], "b": 2}')
    assert matches("error: x\nnext", "error: x\n  next\n")
    assert not matches("exit 2", "exit 3")


# ------------------------------------------------------------------------------------------------
# Running blocks
# ------------------------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(ROOT / ".venv")
    env.pop("PYTHONPATH", None)
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.fixture()
def workdir(tmp_path: Path) -> Path:
    for name in LINKED:
        if (ROOT / name).exists():
            (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=TIMEOUT, stdin=subprocess.DEVNULL)


def _transcript(text: str) -> Iterator[tuple[str, str]]:
    """(command, expected output) pairs of a ``$ `` transcript."""
    cmd: list[str] = []
    out: list[str] = []
    for line in text.splitlines():
        if line.startswith("$ "):
            if cmd:
                yield "\n".join(cmd), "\n".join(out)
            cmd, out = [line[2:]], []
        elif cmd and not out and line.startswith((" ", "\t")):
            cmd.append(line)
        elif cmd:
            out.append(line)
    if cmd:
        yield "\n".join(cmd), "\n".join(out)


def _commands(text: str) -> Iterator[tuple[str, str]]:
    """(command, what its ``# {json}`` / ``# -> text`` comment says it prints) of a plain block.

    A command is a line that is not indented, with the indented lines (or the lines after a
    trailing backslash) that follow it; the comment lines right after it that start with ``{`` or
    ``->``, and the comment lines continuing those, are its output.
    """
    cur: list[str] = []
    said: list[str] = []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped[1:].strip()
            if cur and (said or body.startswith(("{", "->"))):
                said.append(body.removeprefix("->").strip())
            continue
        continues = line[:1] in (" ", "\t") or (cur and cur[-1].rstrip().endswith("\\"))
        if cur and continues and not said:
            cur.append(line)
            continue
        if cur:
            yield "\n".join(cur), " ".join(said)
        cur, said = [line], []
    if cur:
        yield "\n".join(cur), " ".join(said)


def _check_sh(block: Block, cwd: Path) -> None:
    pairs = list(_transcript(block.text)) if "\n$ " in "\n" + block.text else None
    if pairs is None:
        pairs = list(_commands(block.text))
        transcript = False
    else:
        transcript = True
    for cmd, expected in pairs:
        r = _run(["bash", "-e", "-o", "pipefail", "-c", cmd], cwd)
        printed = r.stdout + r.stderr
        assert "Traceback" not in printed, f"{block.id}: {cmd}\n{printed}"
        if not transcript:
            assert r.returncode == 0, f"{block.id}: {cmd} exited {r.returncode}\n{printed}"
        if expected.strip():
            assert matches(expected, printed), (
                f"{block.id}: {cmd}\nexpected (README):\n{expected}\nprinted:\n{printed}")


def _server_up() -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{PORT}/healthz", timeout=1) as r:
            return bool(r.status == 200)
    except OSError:
        return False


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", PORT)) == 0:
            pytest.skip(f"port {PORT} is in use here (the README's server address)")
    cwd = tmp_path_factory.mktemp("serve")
    proc = subprocess.Popen([str(ROOT / ".venv" / "bin" / "layertm"), "serve", "--port", str(PORT)],
                            cwd=cwd, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not _server_up():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("layertm serve did not answer /healthz within 60 s")
            time.sleep(0.2)
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=30)


ALL = blocks()


@pytest.mark.slow
@pytest.mark.parametrize("block", ALL, ids=[b.id for b in ALL])
def test_readme_block(block: Block, workdir: Path, request: pytest.FixtureRequest) -> None:
    if block.marker == "skip":
        pytest.skip(block.why or "marked skip in the README")
    if block.marker == "server":
        request.getfixturevalue("server")
    if block.lang == "python":
        script = workdir / "snippet.py"
        script.write_text(block.text, encoding="utf-8")
        r = _run([str(ROOT / ".venv" / "bin" / "python"), str(script)], workdir)
        assert r.returncode == 0, f"{block.id} exited {r.returncode}\n{r.stdout}\n{r.stderr}"
    else:
        if shutil.which("bash") is None:
            pytest.skip("bash is not installed")
        _check_sh(block, workdir)


def test_every_block_is_run_or_says_why() -> None:
    assert ALL, "no code blocks found in README.md"
    for b in ALL:
        assert b.marker != "skip" or b.why, f"{b.id}: a skipped block must say why"
    assert sys.version_info >= (3, 11)
