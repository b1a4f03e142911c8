"""Pieces shared by the routes: request field types, the CPU slots, error mapping, JSON answers.

The model names, defaults and JSON conversion come from :mod:`service.operations`, the layer the
CLI stands on too, so both front ends offer the same models and print the same JSON.
"""

from __future__ import annotations

import logging
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar, cast

import numpy as np
from fastapi import Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

import tm_core
from service import cost
from service.http_errors import ProblemError
from service.operations.defaults import ANALYTIC_MODELS, DEFAULT_MODEL, MAX_THETA_DEG, MODELS
from service.operations.encoding import jsonable
from service.operations.stacks import stack_for_model
from service.schema import Integer, Number, StackError, StackSpec
from service.settings import LIMITS
from service.worker_pool import CpuPool, InternalError, JobKilled, Overloaded

__all__ = [
    "DEFAULT_MODEL",
    "ERROR_RESPONSES",
    "LIMITS",
    "MODEL_DESCRIPTION",
    "SEED_MAX",
    "Angle",
    "ErrorBody",
    "MCTimeLimit",
    "Model",
    "ModelOrMC",
    "RequestModel",
    "Seed",
    "Unavailable",
    "check_estimate",
    "core_stack",
    "estimate_seconds",
    "finite_json",
    "pool",
    "run_cpu",
    "stack_problems",
]

T = TypeVar("T")
#: The status recorded (never received) for a request whose client went away mid-computation
#: (the code nginx logs for it; not part of the API).
CLIENT_GONE = 499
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
Seed = Integer
#: Largest seed (the Monte Carlo and preview seeds are 32-bit). The bounds go in each field's
#: ``Field(ge=0, le=SEED_MAX)``: in an ``Annotated`` alias over :data:`Integer` pydantic leaves
#: them out of the JSON Schema (it would publish ``"ge"`` instead of ``"minimum"``).
SEED_MAX = 2**32 - 1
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
    503: {
        "model": ErrorBody,
        "description": "No CPU slot free (the queue is full or the wait too long) or the "
        "computation passed its deadline (request_seconds); `Retry-After` says when to retry.",
        "headers": {"Retry-After": {"schema": {"type": "integer"}, "description": "Seconds."}},
    },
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


class MCTimeLimit(Exception):
    """A Monte Carlo run stopped at its deadline (see :mod:`service.routes._mc`)."""


class Unavailable(ProblemError):
    """503 with ``Retry-After``: the worker has no CPU slot for the request now."""

    def __init__(self, loc: str, msg: str, retry_after: int) -> None:
        super().__init__([(loc, msg)], status_code=503)
        self.headers = {"Retry-After": str(retry_after)}


def pool(request: Request) -> CpuPool:
    """This worker's CPU slots, created (and its children started) on first use."""
    state = request.app.state
    cpu = getattr(state, "cpu_pool", None)
    if cpu is None:  # an application used without its lifespan (a bare TestClient)
        cpu = state.cpu_pool = CpuPool.from_settings(state.settings)
    return cpu


def _job(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> tuple[Any, ...]:
    """Run in a CPU slot's child: ``("ok", value)``, ``("problem", [(loc, msg)], note)`` for the
    failures that are the input's, ``("error", traceback)`` for anything else (a bug: 500).

    Floating-point errors raise (FloatingPointError) instead of warning and returning NaN: the
    same policy as the test suite (RuntimeWarnings from tm_core are errors). Underflow to 0
    stays benign.
    """
    try:
        with np.errstate(divide="raise", over="raise", invalid="raise"):
            return ("ok", fn(*args, **kwargs))
    except StackError as e:
        return ("problem", stack_problems(e).problems, None)
    except ProblemError as e:
        return ("problem", e.problems, None)
    except MCTimeLimit as e:
        return ("problem", [{"loc": "samples", "msg": str(e)}], None)
    except ValueError as e:
        return ("problem", [{"loc": "stack", "msg": f"cannot be evaluated: {e}"}], None)
    except (ArithmeticError, RuntimeWarning) as e:  # e.g. 1/eta for an index of 5e-324
        msg = f"cannot be evaluated: numerical failure ({type(e).__name__}: {e})"
        return ("problem", [{"loc": "stack", "msg": msg}], f"numerical failure: {e!r}")
    except Exception:
        return ("error", traceback.format_exc())


async def _disconnected(request: Request) -> None:
    """Return when the client goes away (the body has been read: only the disconnect is left)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


async def run_cpu(request: Request, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run CPU-bound ``fn(*args, **kwargs)`` in one of the worker's CPU slots, a child process.

    ``fn`` and its arguments must be picklable (module-level functions, plain data). First the
    job's cost is estimated from its named arguments (:func:`service.cost.job_work`):
    over ``Limits.request_seconds`` it is refused at once (422 naming the limit and what drives
    the cost); at most ``Settings.quick_seconds`` it may also run in the quick slot. At most
    ``Settings.cpu_threads`` jobs run at once per worker; up to ``queue_max`` wait, each at
    most ``queue_seconds``; beyond that the answer is 503 with ``Retry-After``. A job still
    running after ``Limits.request_seconds`` is killed (503); a job whose client goes away is
    killed at once (within milliseconds of the disconnect) and its route cancelled.

    ``ValueError`` from the model or the exporter (input that the schema lets through but the
    mathematics rejects) becomes a 422 on ``stack``, and so does a floating-point error
    (division by zero, overflow, invalid operation: absurd but schema-valid values such as an
    index of 5e-324), which raises instead of producing NaN. Any other exception is a bug: it is
    logged with its traceback and answered 500.
    """
    cpu = pool(request)
    settings = request.app.state.settings
    limits = settings.limits
    work = cost.job_work(fn, args, kwargs)
    quick = False
    if work is not None:
        est = cost.estimate(work)
        if not est.bounded:  # a Monte Carlo run stops itself at mc_seconds
            check_estimate(request, est.seconds, est.what, est.loc)
        quick = est.seconds <= settings.quick_seconds
    try:
        out = await cpu.run(
            _job, (fn, args, kwargs), limits.request_seconds, lambda: _disconnected(request),
            quick=quick,
        )  # fmt: skip
    except Overloaded as e:
        raise Unavailable("server", f"busy: {e}; retry later", e.retry_after) from None
    except JobKilled as e:
        if e.reason == "deadline":
            msg = (
                f"the computation was stopped after {limits.request_seconds:g} s "
                "(limit request_seconds): ask for a smaller stack, fewer angles or pixels"
            )
            raise Unavailable("server", msg, 1) from None
        raise RuntimeError(f"the CPU slot's process died during the request ({e})") from None
    if out is None:  # the client went away: this answer goes nowhere, the metrics count it
        raise ProblemError([("client", "closed the connection")], status_code=CLIENT_GONE)
    if out[0] == "problem":
        if out[2]:
            log.warning("%s", out[2])
        raise ProblemError([(p["loc"], p["msg"]) for p in out[1]])
    if out[0] == "error":
        raise InternalError(out[1])
    return cast(T, out[1])


def estimate_seconds(
    stack: tm_core.Stack,
    *,
    pixels: int = 0,
    spp: int = 0,
    lobes: int = 0,
    model: str = DEFAULT_MODEL,
) -> float:
    """The estimated CPU seconds of a preview of ``stack`` (:func:`service.cost.estimate`):
    ``pixels`` x ``spp`` samples, with its lobe network if ``lobes``."""
    work = cost.Work(stack, model, pixels=pixels, spp=spp, network=lobes > 0)
    return cost.estimate(work).seconds


def check_estimate(request: Request, seconds: float, what: str, loc: str = "stack") -> None:
    """422 if a request's estimated CPU time is over ``Limits.request_seconds``.

    ``what`` describes the cost drivers in the message, e.g. "64 layers at 512^2 x 16 samples".
    """
    limit = request.app.state.settings.limits.request_seconds
    if seconds > limit:
        raise ProblemError(
            [
                (
                    loc,
                    f"{what} would take about {seconds:.0f} s of CPU, over the {limit:g} s a "
                    "request may compute (limit request_seconds): ask for a smaller stack, "
                    "fewer angles, directions, pixels or samples",
                )
            ]
        )


def finite_json(body: Any) -> JSONResponse:
    """The JSON answer, converted exactly like the CLI's ``--json`` output (``jsonable``:
    NumPy to plain numbers, a non-finite value to null), so HTTP and CLI print the same JSON."""
    return JSONResponse(jsonable(body))
