"""The conductor presets a stack can name as ``"material"``: ``/v1/presets``."""

from __future__ import annotations

from typing import Any

from tm_core.presets import PRESET_SOURCES, PRESET_WAVELENGTHS_NM, PRESETS

__all__ = ["presets_json"]


def presets_json() -> dict[str, Any]:
    """``{"wavelengths_nm": [r, g, b], "presets": {name: {"ior", "k", "source"}}}``."""
    return {
        "wavelengths_nm": list(PRESET_WAVELENGTHS_NM),
        "presets": {
            name: {"ior": list(n), "k": list(k), "source": PRESET_SOURCES.get(name, "")}
            for name, (n, k) in sorted(PRESETS.items())
        },
    }
