"""Helpers shared by the ``layertm`` sub-commands: the CLI side of the operations.

* :func:`cli_command` wraps a handler: :class:`CLIError`, :class:`service.schema.StackError`
  and model ``ValueError`` become one message on stderr and exit code 2, never a traceback.
* :func:`load_stack` / :func:`load_spec` read a stack file through the one schema.
* :func:`check_output_path` / :func:`check_output_dir`: an output file or folder checked
  writable before any work, so a bad ``-o`` fails at once in one line.
* :func:`add_stack_argument`, :func:`add_model_arguments`: the common arguments.
* :func:`angle`, :func:`direction_pair`, :func:`positive_int`: argparse ``type=`` functions.
* :func:`write_json` (stdout, plain lists and numbers), :func:`format_table`,
  :func:`channel_table` and :func:`model_note` for the tables.
* :func:`mc_progress`: the progress bar handed to Monte Carlo runs.

The model names and defaults come from :mod:`service.operations.defaults`, the JSON values from
:mod:`service.operations.encoding`, shared with the HTTP service.
"""

from __future__ import annotations

import argparse
import errno
import functools
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

import tm_core
from service.operations.defaults import (
    DEFAULT_MODEL,
    DEFAULT_SAMPLES,
    DEFAULT_SEED,
    MAX_THETA_DEG,
    MC_MODEL,
    MODELS,
)
from service.operations.encoding import jsonable
from service.operations.stacks import stack_for_model
from service.progress import ProgressBar
from service.schema import StackError, StackSpec, parse_spec

__all__ = [
    "CLIError",
    "add_model_arguments",
    "add_stack_argument",
    "angle",
    "channel_table",
    "check_output_dir",
    "check_output_path",
    "cli_command",
    "direction_pair",
    "format_table",
    "load_spec",
    "load_stack",
    "mc_progress",
    "model_note",
    "positive_int",
    "stack_title",
    "write_json",
]


class CLIError(Exception):
    """A user error: printed as ``layertm: error: <message>`` with exit code 2."""


def _error(message: str, stream: TextIO | None = None) -> int:
    stream = stream or sys.stderr
    for line in message.splitlines() or [""]:
        print(f"layertm: error: {line}", file=stream)
    return 2


Handler = Callable[[argparse.Namespace], int]


def cli_command(handler: Handler) -> Handler:
    """Decorate a sub-command handler: user errors go to stderr with exit code 2.

    Catches :class:`CLIError`, :class:`StackError`, ``ValueError`` raised by the models
    (out-of-domain input they detect), ``ArithmeticError`` from a schema-valid but numerically
    absurd stack (e.g. an index of 5e-324; the HTTP service answers 422 for the same), and
    ``ImportError`` of a model not installed, and ``OSError`` from the file system (disk full,
    an output folder removed meanwhile: the output was checked writable first, see
    :func:`check_output_path`). A closed stdout (``BrokenPipeError``, e.g. piped into ``head``)
    passes through to :func:`service.cli.main`, which ends with 0. Anything else is a bug and
    keeps its traceback.
    """

    @functools.wraps(handler)
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return int(handler(args))
        except CLIError as e:
            return _error(str(e))
        except StackError as e:
            where = getattr(args, "stack", None)
            prefix = f"{where}: " if where else ""
            return _error("\n".join(f"{prefix}{p}" for p in e.problems))
        except ValueError as e:  # a model rejecting input it cannot handle
            return _error(f"{getattr(args, 'model', None) or getattr(args, 'command', '')}: {e}")
        except ArithmeticError as e:
            return _error(f"the stack cannot be evaluated: numerical failure ({e})")
        except ImportError as e:
            return _error(f"model {getattr(args, 'model', '')!r} is not available: {e}")
        except BrokenPipeError:
            raise  # service.cli.main ends quietly (and keeps the exit at 0)
        except OSError as e:  # the file system refused (disk full, a folder gone meanwhile)
            where = f"{e.filename}: " if e.filename else ""
            return _error(f"{where}{e.strerror or e}")

    return wrapped


# --------------------------------------------------------------------------- stack files


def _read(path: str | Path) -> bytes:
    if str(path) == "-":
        return sys.stdin.buffer.read()
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise CLIError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise CLIError(f"{path}: is a directory, not a stack file") from None
    except OSError as e:
        raise CLIError(f"{path}: cannot read: {e.strerror or e}") from None


def load_spec(path: str | Path) -> StackSpec:
    """Read and validate a stack file ("-" is stdin).

    Raises
    ------
    CLIError
        Unreadable file, or an invalid stack: one line per problem, prefixed by the path,
        e.g. ``dusty.json: layers[1].g: must be in (-1, 1)`` or
        ``dusty.json: invalid JSON at line 3, column 7: ...``.
    """
    data = _read(path)
    try:
        return parse_spec(data)
    except StackError as e:
        raise CLIError("\n".join(f"{path}: {p}" for p in e.problems)) from None


def load_stack(path: str | Path, model: str | None = None) -> tm_core.Stack:
    """Read, validate and build the ``tm_core.Stack`` of a stack file.

    If ``model`` is given, also check that the model supports the stack (a diffuse base only
    works with ``mc``), with the same error format.
    """
    spec = load_spec(path)
    if model is None:
        return spec.to_core()
    try:
        return stack_for_model(spec, model)
    except StackError as e:
        raise CLIError("\n".join(f"{path}: {p}" for p in e.problems)) from None


# --------------------------------------------------------------------------- output paths


def _reason(e: OSError) -> str:
    return (e.strerror or str(e)).lower() if e.errno != errno.EROFS else "read-only file system"


def _probe(folder: Path, what: str) -> None:
    """Create and remove a temporary file in ``folder``: the one honest test of writability
    (``os.access`` says yes to root on any folder, and nothing on /proc or a read-only mount)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".layertm-probe.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise CLIError(f"{what}: cannot write in {folder}: {_reason(e)}") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_path(path: str | Path, option: str = "-o/--output") -> Path:
    """Check, before any work, that the file ``path`` can be written (atomically: a temporary
    file in its folder, then a rename over it). Creates nothing that stays.

    Raises
    ------
    CLIError
        One line naming the option and the path: its folder is missing, not a folder or not
        writable, or ``path`` is a directory, e.g.
        ``-o/--output out/x.png: cannot write: folder out does not exist``.
    """
    path = Path(path)
    what = f"{option} {path}"
    if path.is_dir():
        raise CLIError(f"{what}: cannot write: is a directory, not a file")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        raise CLIError(f"{what}: cannot write: folder {folder} does not exist")
    if not folder.is_dir():
        raise CLIError(f"{what}: cannot write: {folder} is not a folder")
    _probe(folder, what)
    return path


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check, before any work, that the folder ``path`` exists and is writable, or can be
    created (its nearest existing ancestor is a writable folder). Creates nothing.

    Raises
    ------
    CLIError
        One line naming the option and the path, e.g. ``--out report.md: exists and is not a
        directory`` or ``--out /proc/x: cannot write in /proc: no such file or directory``.
    """
    path = Path(path)
    what = f"{option} {path}"
    if path.exists() and not path.is_dir():
        raise CLIError(f"{what}: exists and is not a directory")
    ancestor = path.absolute()
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise CLIError(f"{what}: cannot write: {ancestor} is not a folder")
    _probe(ancestor, what)
    return path


# --------------------------------------------------------------------------- arguments


def add_stack_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("stack", metavar="STACK.json", help="stack file (JSON; '-' for stdin)")


def add_model_arguments(
    parser: argparse.ArgumentParser, models: Sequence[str] = MODELS, mc: bool = True
) -> None:
    """``--model`` (default ``DEFAULT_MODEL``, tmx) and, if ``mc``, ``--samples``, ``--seed``,
    ``--quiet``."""
    parser.add_argument(
        "--model",
        choices=list(models),
        default=DEFAULT_MODEL,
        help=f"model to evaluate (default: {DEFAULT_MODEL}; tm6 is the paper's six-flux model)",
    )
    if mc:
        parser.add_argument(
            "--samples",
            type=positive_int,
            default=DEFAULT_SAMPLES,
            metavar="N",
            help=f"Monte Carlo walks per direction for --model mc (default {DEFAULT_SAMPLES})",
        )
        parser.add_argument(
            "--seed",
            type=int,
            default=DEFAULT_SEED,
            metavar="S",
            help=f"Monte Carlo seed (default {DEFAULT_SEED}); same seed, same result",
        )
        parser.add_argument(
            "--quiet", action="store_true", help="no progress bar on stderr for long mc runs"
        )


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{what}: must be finite, got {text!r}")
    return value


def angle(text: str) -> float:
    """argparse type: a polar angle in degrees, in [0, 89.9]."""
    value = _float(text, "angle")
    if not 0.0 <= value <= MAX_THETA_DEG:
        raise argparse.ArgumentTypeError(
            f"polar angle must be in [0, {MAX_THETA_DEG:g}] degrees, got {text}"
        )
    return value


def direction_pair(text: str) -> tuple[float, float]:
    """argparse type: ``THETA,PHI`` in degrees (theta in [0, 89.9], phi any finite value)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected THETA,PHI in degrees, got {text!r}")
    theta = angle(parts[0].strip())
    phi = _float(parts[1].strip(), "phi")
    return theta, phi


# --------------------------------------------------------------------------- output


def write_json(obj: Any, stream: TextIO | None = None) -> None:
    """Write ``obj`` as JSON (one document, trailing newline) to stdout."""
    stream = stream or sys.stdout
    stream.write(json.dumps(jsonable(obj), allow_nan=False) + "\n")


def format_table(
    headers: Sequence[str], rows: Sequence[Sequence[Any]], floatfmt: str = ".4f"
) -> str:
    """A plain aligned text table: floats formatted with ``floatfmt``; columns of numbers
    right-aligned, the others left-aligned."""

    def cell(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return format(float(v), floatfmt)
        return str(v)

    cells = [[cell(v) for v in row] for row in rows]
    widths = [len(h) for h in headers]
    for row in cells:
        for j, c in enumerate(row):
            widths[j] = max(widths[j], len(c))

    def is_number(v: Any) -> bool:
        return isinstance(v, (int, float, np.number)) and not isinstance(v, bool)

    numeric = [bool(rows) and all(is_number(row[j]) for row in rows) for j in range(len(headers))]

    def line(items: Sequence[str]) -> str:
        padded = [
            s.rjust(w) if numeric[j] else s.ljust(w)
            for j, (s, w) in enumerate(zip(items, widths, strict=True))
        ]
        return "  ".join(padded).rstrip()

    out = [line(list(headers)), line(["-" * w for w in widths])]
    out += [line(row) for row in cells]
    return "\n".join(out)


def channel_table(
    key_headers: Sequence[str],
    keys: Sequence[Sequence[Any]],
    quantity: str,
    values: Sequence[Sequence[float]],
    stderr: Sequence[Sequence[float]] | None = None,
) -> str:
    """One row per key: the key columns, ``quantity`` per channel (R, G, B when there are three)
    and, for a Monte Carlo estimate, the standard error per channel."""
    n_c = len(values[0])
    channels = "RGB" if n_c == 3 else [str(c) for c in range(n_c)]
    headers = [*key_headers, *[f"{quantity} {c}" for c in channels]]
    if stderr is not None:
        headers += [f"stderr {c}" for c in channels]
    rows = []
    for i, key in enumerate(keys):
        row = [*key, *values[i]]
        if stderr is not None:
            row += stderr[i]
        rows.append(row)
    return format_table(headers, rows)


def model_note(args: argparse.Namespace) -> str:
    """How the numbers were computed, for a title: the model, and for mc its samples and seed."""
    if args.model == MC_MODEL:
        return f"{args.model}, {args.samples} samples, seed {args.seed}"
    return str(args.model)


def mc_progress(label: str, quiet: bool = False) -> ProgressBar:
    """The progress bar for a Monte Carlo run: silent for the first second, then on stderr."""
    return ProgressBar(label, enabled=not quiet)


def stack_title(stack: tm_core.Stack, path: str) -> str:
    """The title of a stack's tables: its name, or the file name without its extension."""
    return stack.name or Path(path).stem
