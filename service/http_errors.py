"""The one error format of the HTTP service, and the translation of validation errors into it.

Every error answer has the body ``{"detail": [{"loc": "...", "msg": "..."}, ...]}``: the list
holds every problem found, ``loc`` is a field path in the request body written like the CLI's
(``stack.layers[1].g``), or ``body`` / ``header.authorization`` for problems with the request
itself. Stack problems carry the same path (below ``stack.``) and the same message as the CLI,
because both come from :mod:`service.schema`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from fastapi.responses import JSONResponse

from service.schema import StackError, exact, load_json, problems_from_error_dicts

__all__ = [
    "NonFiniteAnswer",
    "ProblemError",
    "check_finite",
    "error_response",
    "format_loc",
    "malformed_json_problems",
    "problems_from_errors",
]


class ProblemError(Exception):
    """Raised by a route for input that is well formed but cannot be processed (422)."""

    def __init__(self, problems: Sequence[tuple[str, str]], status_code: int = 422) -> None:
        super().__init__("; ".join(f"{loc}: {msg}" for loc, msg in problems))
        self.problems = [{"loc": loc, "msg": msg} for loc, msg in problems]
        self.status_code = status_code


class NonFiniteAnswer(RuntimeError):
    """A NaN or infinity in an answer: a model bug, answered as a logged 500, never as null."""


def check_finite(data: Any, what: str) -> None:
    """Raise :class:`NonFiniteAnswer` if ``data`` (nested lists, tuples, dicts, floats) holds a
    NaN or an infinity: the JSON encoder would write it as null, which no client expects."""
    stack: list[tuple[str, Any]] = [("", data)]
    while stack:
        at, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((f"{at}.{k}", v) for k, v in value.items())
        elif isinstance(value, (list, tuple)):
            stack.extend((f"{at}[{i}]", v) for i, v in enumerate(value))
        elif isinstance(value, float) and not math.isfinite(value):
            raise NonFiniteAnswer(f"{what}: {value} at {at or 'the top'}")


def error_response(
    status_code: int,
    problems: Iterable[Mapping[str, str]],
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """An error answer in the service's format."""
    body = {"detail": [{"loc": str(p["loc"]), "msg": str(p["msg"])} for p in problems]}
    return JSONResponse(body, status_code=status_code, headers=dict(headers or {}))


def _is_tag(part: object) -> bool:
    """Pydantic inserts union tags and validator names into ``loc``; the CLI's paths do not."""
    if not isinstance(part, str):
        return False
    return part.startswith(("function-", "tagged-union[", "union[", "json-or-python[")) or (
        "[" in part and part.endswith("]")
    )


def format_loc(loc: Iterable[Any]) -> str:
    """A request-field path written like the CLI's: ``('wo_deg', 2, 0) -> 'wo_deg[2][0]'``.

    Integers become ``[i]``; the names pydantic gives its internal validators and unions are
    dropped. (Paths inside the stack are written by :mod:`service.schema`.)
    """
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _is_tag(part):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


#: Request fields whose length limits are named in the error (field -> (limit name, noun)).
LENGTH_LIMITS: dict[str, tuple[str, str]] = {
    "theta_deg": ("max_angles", "angles"),
    "wo_deg": ("max_directions", "directions"),
}


def _limit_message(err: Mapping[str, Any]) -> str | None:
    """Our message for a list past one of the service's length limits (names the limit)."""
    loc = tuple(err.get("loc", ()))
    if err.get("type") != "too_long" or not loc or loc[-1] not in LENGTH_LIMITS:
        return None
    limit, noun = LENGTH_LIMITS[str(loc[-1])]
    ctx = err.get("ctx") or {}
    return (
        f"at most {ctx.get('max_length')} {noun} are allowed, got {ctx.get('actual_length')} "
        f"(limit {limit})"
    )


#: Request fields whose upper bound is a service limit of another name (field -> the limit, as
#: the 422 names it), and the seed, whose bound is the 32-bit range.
BOUND_NAMES: dict[str, str] = {
    "samples": "limit max_mc_samples",
    "size": "limit max_preview_size",
    "spp": "limit max_preview_spp",
    "seed": "2**32 - 1: seeds are unsigned 32-bit integers",
}


def _bound_message(err: Mapping[str, Any]) -> str | None:
    """``must be <= 100000 (limit max_mc_samples)`` for a top-level field of :data:`BOUND_NAMES`."""
    loc = tuple(err.get("loc", ()))
    if err.get("type") != "less_than_equal" or len(loc) != 1 or loc[0] not in BOUND_NAMES:
        return None
    bound = (err.get("ctx") or {}).get("le")
    if not isinstance(bound, (int, float)):
        return None
    return f"must be <= {exact(bound)} ({BOUND_NAMES[str(loc[0])]})"


def malformed_json_problems(
    errors: Iterable[Mapping[str, Any]], body: Any
) -> list[dict[str, str]] | None:
    """The 400 problems of a body that is not JSON, or None when no error is ``json_invalid``.

    ``body`` is the text FastAPI failed to decode (``RequestValidationError.body``); it is
    decoded again by :func:`service.schema.load_json`, the CLI's decoder, so both front ends
    give the same message: line and column, a trailing comma named as such.
    """
    invalid = [e for e in errors if e.get("type") == "json_invalid"]
    if not invalid:
        return None
    if isinstance(body, (str, bytes, bytearray)):
        try:
            load_json(body)
        except StackError as e:
            return [{"loc": "body", "msg": f"malformed JSON: {p.msg}"} for p in e.problems]
    # not reached for FastAPI's errors (their body is the text that failed); kept total
    pos = invalid[0].get("loc", ("body", "?"))[-1]
    why = (invalid[0].get("ctx") or {}).get("error", "invalid JSON")
    return [{"loc": "body", "msg": f"malformed JSON: {why} at character {pos}"}]


def problems_from_errors(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, str]]:
    """Pydantic error dicts of a request body -> the service's problem list.

    Paths and messages come from :func:`service.schema.problems_from_error_dicts`, the
    translation the CLI uses: errors inside ``stack`` are translated relative to the stack
    document and then prefixed with ``stack.``, so that ``stack.layers[1].g: must be in
    (-1, 1)`` over HTTP is ``layers[1].g: must be in (-1, 1)`` in the CLI.
    """
    out: list[dict[str, str]] = []
    seen: set[tuple[str, str]] = set()

    def add(loc: str, msg: str) -> None:
        if (loc, msg) not in seen:
            seen.add((loc, msg))
            out.append({"loc": loc or "body", "msg": msg})

    for err in errors:
        err = dict(err)
        loc = tuple(err.get("loc", ()))
        if loc and loc[0] == "body":
            loc = loc[1:]
        limit_msg = _limit_message({**err, "loc": loc}) or _bound_message({**err, "loc": loc})
        if limit_msg is not None:
            add(format_loc(loc), limit_msg)
            continue
        prefix = ""
        if loc and loc[0] == "stack":
            prefix, loc = "stack", loc[1:]
        for p in problems_from_error_dicts([{**err, "loc": loc}]):
            if not prefix:
                add(p.loc, p.msg)
            else:
                add(prefix + ("" if p.loc.startswith("[") or not p.loc else ".") + p.loc, p.msg)
    return out
