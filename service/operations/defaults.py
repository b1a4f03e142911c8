"""Model names and the defaults shared by the CLI and the HTTP service, each defined once.

The analytic model names come from the registry ``tm_core.api.MODELS``, the reference models
(brdf and albedo only) from ``tm_core.api.REFERENCE_MODELS``, the default model from
``tm_core.api.DEFAULT_MODEL``; the default number of exported lobes from
``usd_export.DEFAULT_MAX_LOBES``. Nothing here is a copy kept in sync by hand.
"""

from __future__ import annotations

import tm_core
from tm_core.api import DEFAULT_MODEL
from usd_export import DEFAULT_MAX_LOBES

__all__ = [
    "ANALYTIC_MODELS",
    "DEFAULT_MAX_LOBES",
    "DEFAULT_MODEL",
    "DEFAULT_SAMPLES",
    "DEFAULT_SEED",
    "MAX_THETA_DEG",
    "MC_MODEL",
    "MODELS",
    "PLOT_SAMPLES",
    "PREVIEW_ENV",
    "PREVIEW_LIGHT",
    "PREVIEW_SIZE",
    "REFERENCE_MODELS",
]

#: The name of the Monte Carlo reference (``tm_core.mc``), offered beside the analytic models.
MC_MODEL = "mc"
#: The analytic models of ``tm_core.api.MODELS``, the default first.
ANALYTIC_MODELS: tuple[str, ...] = (
    DEFAULT_MODEL,
    *(m for m in tm_core.MODELS if m != DEFAULT_MODEL),
)
#: The models that evaluate brdf and albedo only, with no lobe mixture (``angular``, the
#: noise-free angular solution): ``tm_core.api.REFERENCE_MODELS``. lobes, convert, preview and
#: the exporter refuse them.
REFERENCE_MODELS: tuple[str, ...] = tm_core.api.REFERENCE_MODELS
#: Every model brdf and albedo accept: the analytic ones, the reference ones, then the Monte
#: Carlo reference.
MODELS: tuple[str, ...] = (*ANALYTIC_MODELS, *REFERENCE_MODELS, MC_MODEL)

#: Monte Carlo walks per incident angle (albedo) or per direction pair (brdf).
DEFAULT_SAMPLES = 100_000
#: Seed of the Monte Carlo walks and of the preview's samples: same seed, same result.
DEFAULT_SEED = 0
#: Monte Carlo walks per point of the ``mc`` curves of a plot.
PLOT_SAMPLES = 20_000
#: Largest polar angle accepted, in degrees: the models need cos(theta) > 0.
MAX_THETA_DEG = 89.9

#: Side of the preview sphere in pixels (``layertm preview``): 256 px renders in about 2 s of CPU
#: in a new process (benchmarks/bench_preview.py).
PREVIEW_SIZE = 256
#: Direction (theta, phi) in degrees of the preview's directional light: upper left.
PREVIEW_LIGHT = (45.0, 135.0)
#: Environment of the preview: the procedural studio (softboxes over a grey backdrop) seen through
#: OpenColorIO's ACES view (service/look.py).
PREVIEW_ENV = "studio"
