"""Ornstein-Uhlenbeck exploration noise of paper Table 2 (docs/fhddpg.md §5).

The process is discretised with unit step and no ``dt`` factor::

    x_0 = 0,    x_{t+1} = (1 - theta) x_t + sigma * eps_t,    eps_t ~ N(0, 1)

The standard normals ``eps`` are drawn by the caller, in its fixed order of
draws, and passed in: the noise itself never touches a random generator.
FH-DDPG resets it at the start of every step, the DDPG baseline at the start of
every episode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["OUNoise"]

Array = NDArray[np.float64]


class OUNoise:
    """Independent OU processes, one per entry of an array of ``shape``.

    Parameters
    ----------
    theta : mean reversion, in [0, 1].
    sigma : scale of the innovations [m/s^2].
    shape : shape of the state, e.g. ``(R, T)``: one process per member and batch slot.
    """

    def __init__(self, theta: float, sigma: float, shape: tuple[int, ...]) -> None:
        self.theta, self.sigma, self.shape = float(theta), float(sigma), shape
        self.state: Array = np.zeros(shape)
        """The last value ``x_t``, ``shape``."""

    def reset(self) -> None:
        """Restart every process at ``x = 0``."""
        self.state = np.zeros(self.shape)

    def path(self, eps: Array) -> Array:
        """The next ``n`` values ``(n, *shape)`` driven by standard normals ``eps (n, *shape)``.

        The state advances to the last of them, so consecutive calls continue one path.
        """
        out = np.empty(eps.shape)
        x = self.state
        for t in range(eps.shape[0]):
            x = (1.0 - self.theta) * x + self.sigma * eps[t]
            out[t] = x
        self.state = x
        return out
