"""The JSON Schema of a stack file: ``layertm schema`` (the HTTP service publishes the same
schema inside its OpenAPI document)."""

from __future__ import annotations

from typing import Any

from service.schema import StackSpec

__all__ = ["stack_schema"]


def stack_schema() -> dict[str, Any]:
    """The JSON Schema generated from :class:`service.schema.StackSpec`."""
    return StackSpec.model_json_schema()
