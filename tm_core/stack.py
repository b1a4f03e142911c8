"""The layered stack as plain frozen dataclasses, and its resolution into components.

Layers are listed top to bottom. Each dataclass checks only what the mathematics needs (finite
values, valid ranges) and raises ``ValueError`` naming the parameter; the JSON schema with its
field-path messages lives outside ``tm_core`` (``service.schema``).

Index conventions (see ``docs/notation.md``):

* ``Dielectric.ior`` is the absolute index of the material *below* the interface.
* A ``Medium`` takes the index of the nearest dielectric above it, or the ambient index.
* ``Conductor.ior`` / ``Conductor.k`` are absolute (vacuum-referenced); the models divide them by
  the index of the medium above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = [
    "Component",
    "Conductor",
    "Dielectric",
    "Diffuse",
    "Layer",
    "Medium",
    "Stack",
    "spectral",
]

#: An interface with ``|eta - 1|`` below this is index-matched: "no component"
#: (docs/kernels.md#components-that-are-not-there).
INDEX_MATCH_EPS = 1e-5


def spectral(value: float | Sequence[float], name: str) -> tuple[float, ...]:
    """Normalise a number or a per-channel sequence to a tuple of finite floats."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: must be a number or a sequence of numbers, got {value!r}")
    if np.ndim(value) == 0:
        # 0-d: a number or a NumPy scalar (np.ndim does not narrow the type for mypy)
        values: tuple[float, ...] = (float(value),)  # type: ignore[arg-type]
    else:
        values = tuple(float(v) for v in value)  # type: ignore[union-attr]  # (as above)
        if not values:
            raise ValueError(f"{name}: must have at least one channel")
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name}: must be finite, got {v}")
    return values


def _channels(value: tuple[float, ...] | float) -> tuple[float, ...]:
    """A spectral field of a layer: a tuple once the layer's ``__post_init__`` has run."""
    return value if isinstance(value, tuple) else (float(value),)


def _scalar(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    return v


def _check_alpha(alpha: float) -> float:
    a = _scalar(alpha, "alpha")
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"alpha: must be in [0, 1], got {a}")
    return a


@dataclass(frozen=True, slots=True)
class Dielectric:
    """A rough (GGX) dielectric interface; ``ior`` is the absolute index below it."""

    ior: float
    alpha: float = 0.0

    def __post_init__(self) -> None:
        ior = _scalar(self.ior, "ior")
        if ior <= 0:
            raise ValueError(f"ior: must be > 0, got {ior}")
        object.__setattr__(self, "ior", ior)
        object.__setattr__(self, "alpha", _check_alpha(self.alpha))


@dataclass(frozen=True, slots=True)
class Medium:
    """A homogeneous slab with Henyey-Greenstein scattering.

    ``thickness`` and ``1/sigma`` share one length unit. ``sigma_s``/``sigma_a`` are spectral.
    """

    thickness: float
    sigma_s: tuple[float, ...] | float
    sigma_a: tuple[float, ...] | float = 0.0
    g: float = 0.0

    def __post_init__(self) -> None:
        d = _scalar(self.thickness, "thickness")
        if d < 0:
            raise ValueError(f"thickness: must be >= 0, got {d}")
        object.__setattr__(self, "thickness", d)
        for name in ("sigma_s", "sigma_a"):
            vals = spectral(getattr(self, name), name)
            if min(vals) < 0:
                raise ValueError(f"{name}: must be >= 0, got {min(vals)}")
            object.__setattr__(self, name, vals)
        g = _scalar(self.g, "g")
        if not -1.0 < g < 1.0:
            raise ValueError(f"g: must be in (-1, 1), got {g}")
        object.__setattr__(self, "g", g)


@dataclass(frozen=True, slots=True)
class Conductor:
    """The opaque conductor base: absolute complex index ``ior + i k`` and GGX roughness."""

    ior: tuple[float, ...] | float
    k: tuple[float, ...] | float
    alpha: float = 0.0

    def __post_init__(self) -> None:
        ior = spectral(self.ior, "ior")
        if min(ior) <= 0:
            raise ValueError(f"ior: must be > 0, got {min(ior)}")
        k = spectral(self.k, "k")
        if min(k) < 0:
            raise ValueError(f"k: must be >= 0, got {min(k)}")
        object.__setattr__(self, "ior", ior)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "alpha", _check_alpha(self.alpha))


@dataclass(frozen=True, slots=True)
class Diffuse:
    """A Lambertian base (Monte Carlo reference only; TM6 rejects it)."""

    albedo: tuple[float, ...] | float

    def __post_init__(self) -> None:
        a = spectral(self.albedo, "albedo")
        if min(a) < 0 or max(a) > 1:
            raise ValueError(f"albedo: must be in [0, 1], got {a}")
        object.__setattr__(self, "albedo", a)


Layer = Dielectric | Medium | Conductor | Diffuse
Base = Conductor | Diffuse


@dataclass(frozen=True, slots=True, eq=False)
class Component:
    """One resolved component of the stack, with indices relative to the medium above.

    kind: "interface" (dielectric, ``eta = n_below / n_above``), "medium", "conductor"
    (``eta``, ``kappa`` spectral and divided by ``n_above``) or "diffuse".
    ``layer`` is the index of the originating layer in ``Stack.layers``.
    Compared by identity (its fields are arrays).
    """

    kind: Literal["interface", "medium", "conductor", "diffuse"]
    layer: int
    n_above: float
    n_below: float
    alpha: float = 0.0
    eta: np.ndarray = field(default_factory=lambda: np.ones(1))
    kappa: np.ndarray = field(default_factory=lambda: np.zeros(1))
    thickness: float = 0.0
    sigma_s: np.ndarray = field(default_factory=lambda: np.zeros(1))
    sigma_a: np.ndarray = field(default_factory=lambda: np.zeros(1))
    g: float = 0.0
    albedo: np.ndarray = field(default_factory=lambda: np.zeros(1))

    @property
    def is_null(self) -> bool:
        """True for a "no component" (index-matched interface, zero-thickness medium)."""
        if self.kind == "interface":
            return bool(abs(float(self.eta.mean()) - 1.0) < INDEX_MATCH_EPS)
        if self.kind == "medium":
            return self.thickness == 0.0
        return False


@dataclass(frozen=True, slots=True)
class Stack:
    """A layered material: layers top to bottom, exactly one base (conductor or diffuse), last.

    Parameters
    ----------
    layers : sequence of Dielectric | Medium | Conductor | Diffuse
        Top to bottom. Any number of dielectrics and media, then one base.
    ambient_ior : float
        Index of the ambient medium above the stack (> 0), default 1.0.
    name : str
        Free-form material name (used by the exporters).
    """

    layers: tuple[Layer, ...]
    ambient_ior: float = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        layers = tuple(self.layers)
        object.__setattr__(self, "layers", layers)
        if not layers:
            raise ValueError("layers: the stack is empty; it needs a base (a conductor)")
        n0 = _scalar(self.ambient_ior, "ambient_ior")
        if n0 <= 0:
            raise ValueError(f"ambient_ior: must be > 0, got {n0}")
        object.__setattr__(self, "ambient_ior", n0)
        for i, layer in enumerate(layers):
            if not isinstance(layer, (Dielectric, Medium, Conductor, Diffuse)):
                raise TypeError(f"layers[{i}]: expected a layer dataclass, got {type(layer)}")
            is_base = isinstance(layer, (Conductor, Diffuse))
            if is_base and i != len(layers) - 1:
                raise ValueError(f"layers[{i}]: the base must be the last layer")
        if not isinstance(layers[-1], (Conductor, Diffuse)):
            raise ValueError(
                "layers: the last layer must be a base: a conductor (or a diffuse base, which only "
                "the Monte Carlo reference tm_core.mc takes)"
            )
        channels = {len(v) for v in self._spectral_values() if len(v) > 1}
        if len(channels) > 1:
            raise ValueError(f"layers: spectral values disagree on the channel count {channels}")

    def _spectral_values(self) -> list[tuple[float, ...]]:
        out: list[tuple[float, ...]] = []
        for layer in self.layers:
            if isinstance(layer, Medium):
                out += [_channels(layer.sigma_s), _channels(layer.sigma_a)]
            elif isinstance(layer, Conductor):
                out += [_channels(layer.ior), _channels(layer.k)]
            elif isinstance(layer, Diffuse):
                out.append(_channels(layer.albedo))
        return out

    @property
    def n_channels(self) -> int:
        """Number of spectral channels (1 if every spectral value is a single number)."""
        return max([len(v) for v in self._spectral_values()] + [1])

    @property
    def base(self) -> Base:
        base = self.layers[-1]
        assert isinstance(base, Conductor | Diffuse)  # checked in __post_init__
        return base

    def components(self) -> list[Component]:
        """Resolve the layers into components with relative indices, top to bottom.

        Spectral arrays are broadcast to ``n_channels``. Null components (index-matched
        interfaces, zero-thickness media) are kept, flagged by ``Component.is_null``.
        """
        c = self.n_channels

        def arr(v: tuple[float, ...] | float) -> np.ndarray:
            return np.broadcast_to(np.asarray(v, dtype=float), (c,)).copy()

        n = self.ambient_ior
        out: list[Component] = []
        for i, layer in enumerate(self.layers):
            if isinstance(layer, Dielectric):
                out.append(
                    Component(
                        "interface",
                        i,
                        n,
                        layer.ior,
                        alpha=layer.alpha,
                        eta=np.full(c, layer.ior / n),
                        kappa=np.zeros(c),
                    )
                )
                n = layer.ior
            elif isinstance(layer, Medium):
                out.append(
                    Component(
                        "medium",
                        i,
                        n,
                        n,
                        thickness=layer.thickness,
                        sigma_s=arr(layer.sigma_s),
                        sigma_a=arr(layer.sigma_a),
                        g=layer.g,
                    )
                )
            elif isinstance(layer, Conductor):
                out.append(
                    Component(
                        "conductor",
                        i,
                        n,
                        float("nan"),
                        alpha=layer.alpha,
                        eta=arr(layer.ior) / n,
                        kappa=arr(layer.k) / n,
                    )
                )
            else:
                out.append(Component("diffuse", i, n, float("nan"), albedo=arr(layer.albedo)))
        return out
