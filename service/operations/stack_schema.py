"""The JSON Schema of a stack file: ``layertm schema`` (the HTTP service publishes the same
schema inside its OpenAPI document)."""

from __future__ import annotations

from typing import Any

from service.schema import StackSpec, textured_stack_schema

__all__ = ["stack_schema"]


def stack_schema(textured: bool = False) -> dict[str, Any]:
    """The JSON Schema generated from :class:`service.schema.StackSpec` (every command's and
    the HTTP service's); with ``textured``, that of ``layertm bake``'s stack files, whose
    numeric layer fields may also be texture references."""
    return textured_stack_schema() if textured else StackSpec.model_json_schema()
