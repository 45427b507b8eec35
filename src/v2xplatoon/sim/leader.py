"""Leader (or two-vehicle predecessor) input models (docs/model.md §8).

A model draws a whole episode's leader inputs at once, ``(B, K)`` [m/s^2], from
an explicit ``numpy.random.Generator``: the same generator state gives the same
inputs for every controller and SSDP (common random numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from v2xplatoon.sim.params import PlatoonParams

__all__ = ["LeaderModel", "GaussianLeader", "ProfileLeader", "make_leader"]


@runtime_checkable
class LeaderModel(Protocol):
    """Draws leader control inputs for ``batch`` episodes of ``horizon`` steps."""

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """Return ``(batch, horizon)`` inputs [m/s^2], already clipped to the input bounds."""
        ...


@dataclass(frozen=True)
class GaussianLeader:
    """I.i.d. Gaussian inputs per step, clipped to ``[u_min, u_max]`` (docs/model.md §8)."""

    mean: float = 0.0
    """Mean of the input [m/s^2]."""
    std: float = 1.0
    """Standard deviation of the input before clipping [m/s^2]; >= 0."""
    u_min: float = -2.6
    """Lower clip [m/s^2]."""
    u_max: float = 2.6
    """Upper clip [m/s^2]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"leader_std: must be >= 0 [m/s^2], got {self.std}")
        if not math.isfinite(self.mean):
            raise ValueError(f"leader_mean: must be finite, got {self.mean}")

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """``(batch, horizon)`` clipped Gaussian inputs."""
        z = rng.standard_normal((batch, horizon))
        return np.clip(self.mean + self.std * z, self.u_min, self.u_max)

    def sample_step(self, rng: np.random.Generator, batch: int) -> NDArray[np.float64]:
        """``(batch,)`` inputs for one step (used when sweeping start states)."""
        return self.sample(rng, batch, 1)[:, 0]


@dataclass(frozen=True)
class ProfileLeader:
    """A recorded input profile of shape ``(K,)`` (same for all episodes) or ``(B, K)``."""

    profile: NDArray[np.float64]
    """Leader inputs [m/s^2]."""
    u_min: float = -2.6
    u_max: float = 2.6

    def __init__(self, profile: ArrayLike, u_min: float = -2.6, u_max: float = 2.6) -> None:
        arr = np.asarray(profile, dtype=np.float64)
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise ValueError(f"leader profile: needs shape (K,) or (B, K), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("leader profile: entries must be finite")
        object.__setattr__(self, "profile", arr)
        object.__setattr__(self, "u_min", u_min)
        object.__setattr__(self, "u_max", u_max)

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """The profile broadcast to ``(batch, horizon)``; ``rng`` is unused."""
        arr = self.profile if self.profile.ndim == 2 else self.profile[None, :]
        if arr.shape[1] < horizon:
            raise ValueError(
                f"leader profile: has {arr.shape[1]} steps, the episode needs {horizon}"
            )
        if arr.shape[0] not in (1, batch):
            raise ValueError(f"leader profile: has {arr.shape[0]} episodes, the batch has {batch}")
        return np.clip(np.broadcast_to(arr[:, :horizon], (batch, horizon)), self.u_min, self.u_max)


def make_leader(
    params: PlatoonParams,
    leader_std: float = 1.0,
    leader_mean: float = 0.0,
    profile: ArrayLike | None = None,
) -> LeaderModel:
    """The default Gaussian model, or a :class:`ProfileLeader` when ``profile`` is given."""
    if profile is not None:
        return ProfileLeader(profile, params.u_min, params.u_max)
    return GaussianLeader(leader_mean, leader_std, params.u_min, params.u_max)
