"""The time guard of the reference models (``angular``) on ``/v1/brdf`` and ``/v1/albedo``.

The angular solution's set-up takes seconds per new stack and grows steeply with the ordinates
its regions need (``tm_core.models.angular.setup_seconds``: a rough coat over a metal ~2 s, four
coats of distinct indices ~7 s, sixteen over a minute); a request whose estimate is over
``request_seconds`` is refused before it takes a CPU slot, with a 422 naming ``model``.
"""

from __future__ import annotations

from fastapi import Request

import tm_core
from service.routes._common import check_estimate

__all__ = ["check_reference_cost"]


def check_reference_cost(request: Request, stack: tm_core.Stack) -> None:
    """422 (loc ``model``) if the angular set-up of ``stack`` is estimated over the limit."""
    from tm_core.models import angular

    seconds = angular.setup_seconds(stack)
    layers = len(stack.layers)
    check_estimate(
        request, seconds,
        f"the angular solution of this {layers}-layer stack (model angular; use tmx for large"
        " stacks)",
        loc="model",
    )  # fmt: skip
