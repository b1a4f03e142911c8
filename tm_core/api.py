"""The public model API: one function per question, dispatched on ``model``.

An analytic model is a :data:`LobeModel`, a callable ``(stack, cos_theta_i) -> Lobes``;
everything else (albedo, f, pdf, sample) is computed from the lobe mixture by
:mod:`tm_core.bsdf`, so all analytic models share one consistent evaluate / pdf / sample triple.
The Monte Carlo reference (``tm_core.mc``) returns estimates with standard errors and has its
own entry points.

``model`` is a name of the registry :data:`MODELS` (``"tmx"``, ``"tm6"``, ``"belcour"``) or a
:data:`LobeModel` itself, e.g. ``functools.partial(tmx.stack_to_lobes, features=...)`` to study
a variant without touching the registry. ``DEFAULT_MODEL`` (``"tmx"``) is the model every entry
point uses when ``model`` is not given, here and in the layers above (``usd_export``, the
``layertm`` CLI, the HTTP service); pass ``model="tm6"`` for the faithful six-flux model of the
paper, ``"belcour"`` for the baseline.

``brdf`` and ``albedo`` also take the names of :data:`REFERENCE_MODELS`: ``"angular"``, the
noise-free angular solution of :mod:`tm_core.models.angular` at its default resolution (f and
the albedo evaluated directly, no lobe mixture; its set-up is 0.1-5 s per new stack,
docs/angular.md). ``lobes``, ``sample`` and ``pdf`` refuse them (ValueError naming ``model``).

>>> list(MODELS)
['tmx', 'tm6', 'belcour']
>>> REFERENCE_MODELS
('angular',)
>>> from tm_core.models import tm6
>>> MODELS["tm6"] is tm6.stack_to_lobes
True
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING, TypeAlias

import numpy as np

from tm_core.lobes import Lobes
from tm_core.stack import Stack

if TYPE_CHECKING:  # bsdf (and the kernels) are imported on first use: import tm_core stays light
    from tm_core.bsdf import LobeSample
    from tm_core.models.angular import AngularBSDF

__all__ = [
    "DEFAULT_MODEL",
    "MODELS",
    "REFERENCE_MODELS",
    "LobeModel",
    "ModelRegistry",
    "albedo",
    "brdf",
    "lobes",
    "pdf",
    "resolve_model",
    "sample",
]

#: An analytic model: ``(stack, cos_theta_i (...)) -> Lobes`` with batch shape ``(...)``.
LobeModel: TypeAlias = Callable[[Stack, np.ndarray], Lobes]
#: A progress callback: receives the fraction done, 0 to 1.
Progress: TypeAlias = Callable[[float], None]


class ModelRegistry(Mapping[str, LobeModel]):
    """A read-only mapping of model names to :data:`LobeModel` callables, in registration order.

    Each entry is a loader that imports its model's module on lookup, so that ``import tm_core``
    does not import the models (and SciPy with them); membership tests and iteration import
    nothing. The values are the models' own functions (``MODELS["tmx"] is
    tmx.stack_to_lobes``).
    """

    __slots__ = ("_loaders", "_scoped")

    def __init__(self, loaders: Mapping[str, Callable[[], LobeModel]]) -> None:
        self._loaders = dict(loaders)
        self._scoped: dict[str, LobeModel] = {}

    def __getitem__(self, name: str) -> LobeModel:
        if name in self._scoped:
            return self._scoped[name]
        return self._loaders[name]()

    def __contains__(self, name: object) -> bool:
        return name in self._loaders or name in self._scoped

    def __iter__(self) -> Iterator[str]:
        yield from self._loaders
        yield from self._scoped

    def __len__(self) -> int:
        return len(self._loaders) + len(self._scoped)

    def __repr__(self) -> str:
        return f"ModelRegistry({list(self)})"

    def __setitem__(self, name: str, model: object) -> None:
        """Refused: pass the callable as ``model=``, or name it with :meth:`registered`."""
        raise TypeError(
            "MODELS is read-only: pass the callable as model=..., or name it for the length of a"
            " with block: `with tm_core.api.MODELS.registered(name, model): ...`"
        )

    @contextmanager
    def registered(self, name: str, model: LobeModel) -> Iterator[str]:
        """Make ``model`` known as ``name`` inside a ``with`` block (for tests); yields ``name``.

        For the layers that take models by name only (an exporter that records the name, a
        request schema). Code that holds the callable passes it as ``model=`` instead.
        """
        if name in self:
            raise ValueError(f"model: {name!r} is already registered")
        self._scoped[name] = model
        try:
            yield name
        finally:
            del self._scoped[name]


def _tmx() -> LobeModel:
    from tm_core.models import tmx

    return tmx.stack_to_lobes


def _tm6() -> LobeModel:
    from tm_core.models import tm6

    return tm6.stack_to_lobes


def _belcour() -> LobeModel:
    from tm_core.models import belcour

    return belcour.stack_to_lobes


#: The analytic models by name: ``tmx`` (the default), ``tm6``, ``belcour``.
MODELS = ModelRegistry({"tmx": _tmx, "tm6": _tm6, "belcour": _belcour})
#: The model used when none is named: ``tmx``, the analytic model closest to the Monte Carlo
#: reference (``scripts/accuracy_study.py``). The one place the default is set: usd_export, the
#: CLI and the HTTP service take theirs from here.
DEFAULT_MODEL = "tmx"
#: Models that evaluate f and the albedo directly, without a lobe mixture, for :func:`brdf` and
#: :func:`albedo` only: ``angular`` (:func:`tm_core.models.angular.solve` at its default
#: resolution; the same transport problem as ``tm_core.mc``, without its noise).
REFERENCE_MODELS: tuple[str, ...] = ("angular",)


def _reference_refused(name: str) -> ValueError:
    return ValueError(
        f"model: {name!r} evaluates brdf and albedo only (it is not a lobe mixture): use one"
        f" of {sorted(MODELS)} for lobes, sample and pdf"
    )


def resolve_model(model: str | LobeModel) -> LobeModel:
    """The :data:`LobeModel` named by ``model`` (a key of :data:`MODELS`), or ``model`` itself.

    Raises ValueError for an unknown name or a name of :data:`REFERENCE_MODELS` (no lobes),
    TypeError for anything neither a name nor callable.
    """
    if isinstance(model, str):
        if model in REFERENCE_MODELS:
            raise _reference_refused(model)
        if model not in MODELS:
            raise ValueError(
                f"model: must be one of {sorted(MODELS)} (or, for brdf and albedo,"
                f" {', '.join(REFERENCE_MODELS)}), got {model!r}"
            )
        return MODELS[model]
    if callable(model):
        return model
    raise TypeError(f"model: must be a name of MODELS or a LobeModel, got {type(model).__name__}")


def _checked_cos(cos_theta_i: np.ndarray | float) -> np.ndarray:
    mu = np.asarray(cos_theta_i, dtype=float)
    if not np.all(np.isfinite(mu)) or np.any((mu <= 0) | (mu > 1)):
        raise ValueError("cos_theta_i: must be finite and in (0, 1]")
    return mu


def _angular(stack: Stack, progress: Progress | None) -> AngularBSDF:
    """The angular solution of ``stack`` at its default resolution (cached by the solver)."""
    from tm_core.models import angular

    return angular.solve(stack, progress=progress)


def lobes(
    stack: Stack, cos_theta_i: np.ndarray | float, model: str | LobeModel = DEFAULT_MODEL
) -> Lobes:
    """The GGX lobe mixture of ``stack`` for incident cosines ``cos_theta_i`` (...), in (0, 1]."""
    mu = _checked_cos(cos_theta_i)
    return resolve_model(model)(stack, mu)


def albedo(
    stack: Stack,
    cos_theta_i: np.ndarray | float,
    model: str | LobeModel = DEFAULT_MODEL,
    *,
    progress: Progress | None = None,
) -> np.ndarray:
    """Directional albedo (..., C): the integral of f cos(theta_o) over the upper hemisphere
    (for ``"angular"``: everything that leaves the top, delta reflections included).

    ``progress`` receives the fraction done of a reference model's set-up (a progress bar; the
    lobe models, whose set-up takes milliseconds, do not call it).
    """
    from tm_core import bsdf

    if isinstance(model, str) and model in REFERENCE_MODELS:
        return _angular(stack, progress).albedo(_checked_cos(cos_theta_i))
    return bsdf.albedo(lobes(stack, cos_theta_i, model))


def _cos(wi: np.ndarray) -> np.ndarray:
    """The incident cosines the lobes are computed for, clamped into (0, 1]."""
    from tm_core.kernels.ggx import GRAZING_COS

    return np.clip(np.asarray(wi, dtype=float)[..., 2], GRAZING_COS, 1.0)


def brdf(
    stack: Stack,
    wi: np.ndarray,
    wo: np.ndarray,
    model: str | LobeModel = DEFAULT_MODEL,
    *,
    progress: Progress | None = None,
) -> np.ndarray:
    """f(wi, wo) without cosines, (..., C); 0 where either direction is below the horizon.

    For ``"angular"``: the non-delta part of f (a smooth top's mirror reflection is not in it,
    as in ``tm_core.mc.brdf``); ``wi`` and ``wo`` broadcast against each other. ``progress``:
    as in :func:`albedo`.
    """
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    if isinstance(model, str) and model in REFERENCE_MODELS:
        return _angular(stack, progress).f(wi, np.asarray(wo, dtype=float))
    return bsdf.evaluate(lobes(stack, _cos(wi), model), wi, np.asarray(wo, dtype=float))


def pdf(
    stack: Stack, wi: np.ndarray, wo: np.ndarray, model: str | LobeModel = DEFAULT_MODEL
) -> np.ndarray:
    """Solid-angle density (...) of ``sample`` for outgoing ``wo``."""
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    return bsdf.pdf(lobes(stack, _cos(wi), model), wi, np.asarray(wo, dtype=float))


def sample(
    stack: Stack, wi: np.ndarray, u: np.ndarray, model: str | LobeModel = DEFAULT_MODEL
) -> LobeSample:
    """Importance-sample outgoing directions; ``u`` (..., 3) uniforms, u[..., 0] picks the lobe."""
    from tm_core import bsdf

    wi = np.asarray(wi, dtype=float)
    return bsdf.sample(lobes(stack, _cos(wi), model), wi, np.asarray(u, dtype=float))
