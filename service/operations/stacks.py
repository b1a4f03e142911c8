"""A validated stack spec as the ``tm_core.Stack`` an operation evaluates, checked for a model."""

from __future__ import annotations

import tm_core
from service.operations.defaults import MC_MODEL
from service.schema import Problem, StackError, StackSpec

__all__ = ["check_model_support", "stack_for_model"]


def check_model_support(stack: tm_core.Stack, model: str) -> None:
    """Raise :class:`StackError` if ``model`` cannot evaluate ``stack``.

    The analytic models (tmx, tm6, belcour) need a conductor base; the schema also accepts a
    diffuse base, which only the Monte Carlo reference (``"mc"``) evaluates.
    """
    base = stack.layers[-1]
    if model != MC_MODEL and isinstance(base, tm_core.Diffuse):
        where = f"layers[{len(stack.layers) - 1}]"
        why = f"a diffuse base is not supported by {model} (only the mc model accepts it)"
        raise StackError([Problem(where, why)])


def stack_for_model(spec: StackSpec, model: str) -> tm_core.Stack:
    """``spec.to_core()``, checked with :func:`check_model_support` for ``model``.

    Raises
    ------
    StackError
        The model cannot evaluate the stack (paths relative to the stack document).
    ValueError
        The core's own checks of the layers (a valid spec should never fail them).
    """
    stack = spec.to_core()
    check_model_support(stack, model)
    return stack
