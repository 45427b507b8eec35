"""Refuse sizes that cannot fit in memory before allocating them.

An evaluation of ``B`` episodes of ``K`` steps records the whole trajectory
(:func:`~v2xplatoon.sim.rollout.rollout`), a V2X channel keeps ``max_delay``
lags of every message, and an FH-DDPG run keeps the weights of all ``K - 1``
steps of every member (:class:`~v2xplatoon.fhddpg.store.StepStore`). The
estimates below count those arrays (a lower bound: temporaries come on top),
and :func:`check_memory` refuses one above the memory available now, with
both numbers in the message, instead of a ``MemoryError`` with a traceback or
the kernel killing the process.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

__all__ = [
    "available_bytes",
    "check_memory",
    "evaluation_bytes",
    "channel_bytes",
    "weights_bytes",
    "check_training_memory",
    "GIB",
]

GIB = 1024**3
FLOAT64 = 8  # [bytes]
FLOAT32 = 4  # [bytes]
_STATE_FIELDS = 5  # PlatoonState: spacing_error, speed_error, acc, position, velocity


def available_bytes() -> int:
    """Memory this process may still allocate [bytes]: ``MemAvailable`` of /proc/meminfo
    (free plus reclaimable caches), else ``os.sysconf``'s free pages, else its total."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    page = os.sysconf("SC_PAGE_SIZE")
    for name in ("SC_AVPHYS_PAGES", "SC_PHYS_PAGES"):
        try:
            return int(os.sysconf(name)) * page
        except (ValueError, OSError):
            continue
    return 1 << 62  # pragma: no cover - no way to ask: do not refuse


def check_memory(what: str, nbytes: float) -> None:
    """``ValueError`` when ``what`` needs more than the memory available now.

    The message reads "<what>: needs ~X GiB, this machine has Y GiB available".
    """
    have = available_bytes()
    if nbytes > have:
        raise ValueError(
            f"{what}: needs ~{nbytes / GIB:.1f} GiB, this machine has {have / GIB:.1f} GiB "
            "available; use fewer episodes, a shorter horizon or a smaller delay"
        )


def evaluation_bytes(episodes: int, horizon: int, n_vehicles: int) -> int:
    """Bytes of one evaluation's arrays: the leader's ``(B, K)`` inputs and the recorded
    trajectory, ``(K + 1, B, N)`` per state field plus ``(K, B, N)`` inputs and rewards."""
    b, k, n = int(episodes), int(horizon), int(n_vehicles)
    return FLOAT64 * (b * k + _STATE_FIELDS * (k + 1) * b * n + 2 * k * b * n)


def channel_bytes(batch: int, n_vehicles: int, links: int, max_delay: int) -> int:
    """Bytes of a :class:`~v2xplatoon.sim.channel.ChannelState` of ``batch`` episodes and
    its per-step copy: ``L = max(max_delay, 1)`` lags of ``(B, L, N, 4)`` float64 messages
    and ``(B, L, M)`` int8 delays (pass the lags kept as ``max_delay`` when a log of past
    inputs keeps more)."""
    lags = max(int(max_delay), 1)
    per_copy = int(batch) * lags * (int(n_vehicles) * 4 * FLOAT64 + int(links))
    return 2 * per_copy


def weights_bytes(members: int, horizon: int, obs_dim: int, hidden: Sequence[Sequence[int]]) -> int:
    """Bytes of the per-step float32 weights of ``members`` FH-DDPG members over a horizon
    of ``K`` steps (``K - 1`` trained steps); ``hidden`` holds the actor's and the critic's
    hidden sizes (the critic also reads the action)."""
    total = 0
    for i, sizes in enumerate(hidden):
        width = obs_dim + (1 if i else 0)
        for out in (*sizes, 1):
            total += (width + 1) * out
            width = out
    return FLOAT32 * int(members) * max(int(horizon) - 1, 0) * total


def check_training_memory(spec: Any) -> None:
    """``ValueError`` when the run of ``spec`` (a :class:`~v2xplatoon.runs.spec.TrainSpec`)
    cannot fit: the stored weights of every step and member, and its evaluation."""
    from v2xplatoon.sim.ssdp import get_ssdp

    p, cfg = spec.platoon_params(), spec.fhddpg_config()
    width = max(
        get_ssdp(spec.member_ssdp(s)).dim(spec.controlled, p.n_vehicles) for s in spec.ssdps
    )
    hidden = (cfg.actor_hidden, cfg.critic_hidden)
    store = weights_bytes(len(spec.members), p.horizon, width, hidden)
    evaluation = evaluation_bytes(spec.eval_episodes, p.horizon, p.n_vehicles)
    check_memory(
        f"training {len(spec.members)} member(s) over horizon {p.horizon} "
        f"(eval_episodes {spec.eval_episodes})",
        store + evaluation,
    )
