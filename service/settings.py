"""Settings of the HTTP service: the optional API key, the request limits, the CPU slots.

The limits are part of the API: they appear in the OpenAPI schema (``maxItems``, ``maximum``) and
in the 422 messages that name them, so the request types read them from the module constant
:data:`LIMITS` when they are defined. ``Settings`` carries what a deployment may change;
``Settings.from_env()`` reads it from ``LAYERTM_*`` variables, so that every uvicorn worker
process (started by ``layertm serve --workers N``) builds the same settings from the environment
it inherits.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypeVar

from service.schema import MAX_LAYERS, MAX_NAME_CHARS

__all__ = ["LIMITS", "Limits", "Settings"]


@dataclass(frozen=True, slots=True)
class Limits:
    """Hard request limits: each bounds the time or the memory one request can take.

    Three are read per application, from ``Settings.limits``: ``max_body_bytes`` (by the body
    middleware), ``mc_seconds`` (by the Monte Carlo routes) and ``request_seconds`` (by the CPU
    slots and the cost estimates); the others shape the request
    schema and are read from :data:`LIMITS` when the request types are defined, so a
    ``Settings(limits=...)`` does not change them. ``max_layers`` and ``max_name_chars`` are the
    stack format's own limits (:data:`service.schema.MAX_LAYERS`, ``MAX_NAME_CHARS``), enforced by
    the schema for the CLI as well, and listed here with the others.

    Measured on a 2-core machine: a 64-layer tm6 stack at 256 angles, or a conversion with 32
    lobes, stays well under a second; the Monte Carlo budget bounds ``samples x angles`` (or
    ``samples x directions``) to keep an ``mc`` request to a few seconds.

    The first tmx (default model) call for a stack pays its per-stack set-up, which grows with
    the number of *distinct* refractive indices (the ordinate grid); measured at 256 angles:
    0.7 s for 8 distinct dielectric indices, 0.8 s for 16, 1.5 s for 32, 4.7 s for 63, and
    2.9 s for 31 distinct coats alternating with 31 distinct media. Later calls for the same
    stack in the same CPU slot are cached (0.05 s). No valid request is refused for it: it is
    within ``request_seconds``, which bounds every CPU-bound request.
    """

    #: Raw request body, bytes (checked before parsing, also for chunked bodies).
    max_body_bytes: int = 256 * 1024
    #: Layers in one stack (the stack schema's limit).
    max_layers: int = MAX_LAYERS
    #: Incident angles in one ``lobes`` / ``albedo`` request.
    max_angles: int = 256
    #: Outgoing directions in one ``brdf`` request.
    max_directions: int = 4096
    #: ``max_lobes`` of a conversion.
    max_lobes: int = 32
    #: Monte Carlo paths per angle or direction.
    max_mc_samples: int = 100_000
    #: Monte Carlo paths in one request: samples x angles (albedo) or x directions (brdf).
    max_mc_work: int = 1_000_000
    #: Wall-clock seconds of one Monte Carlo run (checked at each progress report of the walks).
    mc_seconds: float = 10.0
    #: Characters of a stack name (the stack schema's limit; the export sanitises it further).
    max_name_chars: int = MAX_NAME_CHARS
    #: Side of a ``/v1/preview`` sphere, pixels (512: about 3 s of CPU at 16 samples per pixel).
    max_preview_size: int = 512
    #: Environment samples per pixel of a ``/v1/preview`` picture.
    max_preview_spp: int = 64
    #: Pixels x samples of one preview picture (bounds its time: ~1e7 is a few seconds).
    max_preview_work: int = 512 * 512 * 16
    #: Wall-clock seconds of any CPU-bound request once it has a CPU slot: its child process is
    #: killed at this deadline (503), and a request whose estimated cost is over it is refused
    #: before it starts (422, ``service.routes._common.estimate_seconds``).
    request_seconds: float = 15.0


LIMITS = Limits()
DEFAULT_CPU_THREADS = 2
#: Longest wait of a request for a CPU slot, seconds (then 503 with ``Retry-After``).
DEFAULT_QUEUE_SECONDS = 0.5
#: Resident memory of one CPU slot's child process after a job; over it, the child is replaced.
DEFAULT_SLOT_MEMORY_BYTES = 768 * 2**20
#: Byte budget of tm_core's caches in each CPU slot (``tm_core.set_cache_budget``).
DEFAULT_CACHE_BYTES = 256 * 2**20
#: Estimated CPU seconds up to which a job may run in the quick slot: a small stack's lobes,
#: albedo, BRDF or conversion (0.05-0.2 s) is quick, a 16-layer stack of 8 distinct indices
#: (~0.5 s) is not.
DEFAULT_QUICK_SECONDS = 0.5


N = TypeVar("N", int, float)


def _env_number(
    environ: Mapping[str, str], name: str, default: N, lo: N, hi: N, kind: type[N]
) -> N:
    """``environ[name]`` as ``kind`` (int or float) in [lo, hi]; ``default`` if unset or empty."""
    raw = environ.get(name, "").strip()
    if not raw:
        return default
    try:
        value = kind(raw)
    except ValueError:
        noun = "an integer" if kind is int else "a number"
        raise ValueError(f"{name}: must be {noun}, got {raw!r}") from None
    if not lo <= value <= hi:  # also refuses nan
        raise ValueError(f"{name}: must be in [{lo:g}, {hi:g}], got {raw}")
    return value


def _int_env(environ: Mapping[str, str], name: str, default: int, lo: int, hi: int) -> int:
    return _env_number(environ, name, default, lo, hi, int)


@dataclass(frozen=True, slots=True)
class Settings:
    """What a deployment can configure.

    Parameters
    ----------
    api_key : str or None
        If set, every request except ``GET /healthz`` must carry ``Authorization: Bearer <key>``
        (compared in constant time); otherwise the answer is 401.
    cpu_threads : int
        CPU slots of one worker process: CPU-bound jobs (model evaluation, USD/MaterialX
        authoring) that it runs at the same time, each in its own killable child process
        (:mod:`service.worker_pool`).
    queue_max : int
        Requests that may wait for a CPU slot in one worker (default 2 per slot); one more is
        answered 503 with ``Retry-After`` at once.
    queue_seconds : float
        Longest wait for a CPU slot; then 503 with ``Retry-After``.
    slot_memory_bytes : int
        Memory budget of one CPU slot: a child whose resident memory is over it after a job is
        replaced. A worker's memory is bounded by its own (~200 MB with USD and MaterialX)
        plus ``cpu_threads x slot_memory_bytes``.
    cache_bytes : int
        Byte budget of tm_core's caches in each CPU slot (part of ``slot_memory_bytes``).
    quick_seconds : float
        A job estimated to take at most this many CPU seconds (``service.cost``) is *quick*:
        with two slots or more, one slot runs quick jobs only, at the worker's own priority,
        so that small requests are answered while worst-case ones hold the other slots
        (``service.worker_pool``). 0: no quick slot.
    warm_up : bool
        Start the CPU slots at start-up (lifespan): their forkserver imports the models, USD
        and MaterialX and converts one small stack, so that the first request does not pay for
        the USD schema registry and the MaterialX libraries. False: at the first request.
    limits : Limits
        The request limits (see :class:`Limits`).
    """

    api_key: str | None = None
    cpu_threads: int = DEFAULT_CPU_THREADS
    warm_up: bool = True
    limits: Limits = LIMITS
    queue_max: int = 2 * DEFAULT_CPU_THREADS
    queue_seconds: float = DEFAULT_QUEUE_SECONDS
    slot_memory_bytes: int = DEFAULT_SLOT_MEMORY_BYTES
    cache_bytes: int = DEFAULT_CACHE_BYTES
    quick_seconds: float = DEFAULT_QUICK_SECONDS

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Settings:
        """Settings from ``LAYERTM_API_KEY``, ``LAYERTM_CPU_THREADS``, ``LAYERTM_QUEUE_MAX``,
        ``LAYERTM_QUEUE_SECONDS`` and ``LAYERTM_SLOT_MEMORY_MB`` (defaults otherwise; the queue
        defaults to 2 per slot).

        An empty ``LAYERTM_API_KEY`` means no key.
        """
        env = os.environ if environ is None else environ
        key = env.get("LAYERTM_API_KEY", "")
        threads = _int_env(env, "LAYERTM_CPU_THREADS", DEFAULT_CPU_THREADS, 1, 64)
        memory_mb = _int_env(
            env, "LAYERTM_SLOT_MEMORY_MB", DEFAULT_SLOT_MEMORY_BYTES >> 20, 256, 1 << 20
        )
        return cls(
            api_key=key or None,
            cpu_threads=threads,
            queue_max=_int_env(env, "LAYERTM_QUEUE_MAX", 2 * threads, 0, 4096),
            queue_seconds=_env_number(
                env, "LAYERTM_QUEUE_SECONDS", DEFAULT_QUEUE_SECONDS, 0.0, 600.0, float
            ),
            slot_memory_bytes=memory_mb << 20,
            cache_bytes=min(DEFAULT_CACHE_BYTES, (memory_mb << 20) // 3),
        )

    def __repr__(self) -> str:  # never print the key
        key = "set" if self.api_key else None
        return (
            f"Settings(api_key={key}, cpu_threads={self.cpu_threads}, queue_max={self.queue_max}, "
            f"slot_memory_bytes={self.slot_memory_bytes}, warm_up={self.warm_up})"
        )
