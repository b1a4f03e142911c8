"""Pieces shared by the routes: request field types, the CPU pool, error mapping, JSON answers.

The model names, defaults and JSON conversion come from :mod:`service.operations`, the layer the
CLI stands on too, so both front ends offer the same models and print the same JSON.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

import anyio
import anyio.to_thread
import numpy as np
from fastapi import Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

import tm_core
from service.http_errors import ProblemError
from service.operations.defaults import ANALYTIC_MODELS, DEFAULT_MODEL, MAX_THETA_DEG, MODELS
from service.operations.encoding import jsonable
from service.operations.stacks import stack_for_model
from service.schema import Number, StackError, StackSpec
from service.settings import LIMITS

__all__ = [
    "DEFAULT_MODEL",
    "ERROR_RESPONSES",
    "LIMITS",
    "MODEL_DESCRIPTION",
    "Angle",
    "ErrorBody",
    "MCTimeLimit",
    "Model",
    "ModelOrMC",
    "RequestModel",
    "Seed",
    "core_stack",
    "finite_json",
    "run_cpu",
    "stack_problems",
]

T = TypeVar("T")
log = logging.getLogger("layertm.service")

#: A polar angle in degrees, in [0, 89.9] like the CLI's (the models need cos(theta) > 0).
Angle = Annotated[
    Number,
    Field(
        ge=0.0,
        le=MAX_THETA_DEG,
        description=f"Polar angle from the normal, degrees, in [0, {MAX_THETA_DEG:g}].",
    ),
]

#: The analytic models a request may name, and the same with the Monte Carlo reference: built
#: from the model registry (``service.operations.defaults``), so the OpenAPI schema lists the
#: names (an ``enum``, the default first) and no list is kept in sync by hand. The type checker
#: sees a ``str``: it cannot read a ``Literal`` built at run time.
if TYPE_CHECKING:
    Model = str
    ModelOrMC = str
else:
    Model = Literal[ANALYTIC_MODELS]
    ModelOrMC = Literal[MODELS]
#: A random seed in a request: an unsigned 32-bit integer.
Seed = Annotated[int, Field(ge=0, le=2**32 - 1, strict=True)]
#: OpenAPI text of a ``model`` field: the choices and the default.
MODEL_DESCRIPTION = (
    f"Analytic model: {DEFAULT_MODEL} (default), "
    + ", ".join(m for m in ANALYTIC_MODELS if m != DEFAULT_MODEL)
    + " (tm6: the paper's six-flux model; belcour: the Belcour 2018 baseline)."
)


class RequestModel(BaseModel):
    """Base of the request bodies: unknown fields are errors, like in the stack schema."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Problem(BaseModel):
    loc: str = Field(description="Field path in the request body, e.g. stack.layers[1].g.")
    msg: str = Field(description="The rule that is broken, in the CLI's words.")


class ErrorBody(BaseModel):
    """Every error answer: one entry per problem found."""

    detail: list[Problem]


#: OpenAPI documentation of the error answers shared by the POST routes.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "Malformed JSON."},
    401: {"model": ErrorBody, "description": "Missing or wrong API key (if one is set)."},
    413: {"model": ErrorBody, "description": "Body over the size limit (max_body_bytes)."},
    415: {"model": ErrorBody, "description": "The body is not declared as application/json."},
    422: {"model": ErrorBody, "description": "Invalid stack or request: every problem listed."},
}


def stack_problems(exc: StackError) -> ProblemError:
    """A :class:`StackError` (paths relative to the stack) as a 422 with ``stack.`` paths."""

    def loc(p: str) -> str:
        return "stack" if not p else ("stack" + p if p.startswith("[") else "stack." + p)

    return ProblemError([(loc(p.loc), p.msg) for p in exc.problems])


def core_stack(spec: StackSpec, model: str) -> tm_core.Stack:
    """``spec.to_core()``, checked for ``model``; problems become a 422."""
    try:
        stack = stack_for_model(spec, model)
    except StackError as e:
        raise stack_problems(e) from None
    except ValueError as e:  # the core's own checks (the schema should have caught them)
        raise ProblemError([("stack", str(e))]) from None
    return stack


def _limiter(request: Request) -> anyio.CapacityLimiter:
    state = request.app.state
    limiter = getattr(state, "cpu_limiter", None)
    if limiter is None:  # created on first use, inside the event loop
        limiter = state.cpu_limiter = anyio.CapacityLimiter(state.settings.cpu_threads)
    return limiter


class MCTimeLimit(Exception):
    """A Monte Carlo run stopped at its deadline (see :mod:`service.routes._mc`)."""


def _guarded(call: Callable[[], T]) -> T:
    # Floating-point errors raise (FloatingPointError) instead of warning and returning NaN:
    # the same policy as the test suite (RuntimeWarnings from tm_core are errors), applied per
    # thread (np.errstate is context-local). Underflow to 0 stays benign.
    with np.errstate(divide="raise", over="raise", invalid="raise"):
        return call()


async def run_cpu(request: Request, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run CPU-bound ``fn(*args, **kwargs)`` in a worker thread, off the event loop.

    At most ``Settings.cpu_threads`` jobs run at once per worker process; the others wait
    (without blocking the loop). ``ValueError`` from the model or the exporter (input that the
    schema lets through but the mathematics rejects) becomes a 422 on ``stack``, and so does a
    floating-point error (division by zero, overflow, invalid operation: absurd but schema-valid
    values such as an index of 5e-324), which raises instead of producing NaN.
    """
    call = functools.partial(_guarded, functools.partial(fn, *args, **kwargs))
    try:
        return await anyio.to_thread.run_sync(call, limiter=_limiter(request))
    except StackError as e:
        raise stack_problems(e) from None
    except MCTimeLimit as e:
        raise ProblemError([("samples", str(e))]) from None
    except ValueError as e:
        raise ProblemError([("stack", f"cannot be evaluated: {e}")]) from None
    except (ArithmeticError, RuntimeWarning) as e:  # e.g. 1/eta for an index of 5e-324
        log.warning("numerical failure for a request: %r", e)
        raise ProblemError(
            [("stack", f"cannot be evaluated: numerical failure ({type(e).__name__}: {e})")]
        ) from None


def finite_json(body: Any) -> JSONResponse:
    """The JSON answer, converted exactly like the CLI's ``--json`` output (``jsonable``:
    NumPy to plain numbers, a non-finite value to null), so HTTP and CLI print the same JSON."""
    return JSONResponse(jsonable(body))

