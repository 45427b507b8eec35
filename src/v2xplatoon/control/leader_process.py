r"""A leader model as a linear-Gaussian process, for the exact references (docs/leaders.md §5).

Under a leader with memory the input ``u_0,k`` is no longer independent of the past, so
the exact analysis carries the leader's state

.. math::

    \ell_k = [u_{0,k}, u_{0,k+1}, \dots, u_{0,k+H}], \qquad
    \ell_{k+1} = T \ell_k + c + n\, w_k, \quad w_k \sim N(0, 1),

``H`` the preview (0 without): the planned inputs shift forward and the newest one follows
the model's recursion, ``u_{0,k+H+1} = \rho u_{0,k+H} + (1 - \rho) m + \sigma_w w_k``.
The i.i.d. leader is ``\rho = 0`` (its clipped input is still i.i.d., so its exact
moments keep the references exact under leader clipping); the Gauss-Markov leader has
``\sigma_w = \sqrt{1 - \rho^2}\, \sigma`` and is exact while its clip does not bind.
``\ell_0`` is drawn from the stationary law, as the simulator's leader models start.
Drive-cycle segments and recorded profiles are not linear-Gaussian: no process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.linear_platoon import leader_moments
from v2xplatoon.sim.leader import (
    GaussianLeader,
    GaussMarkovLeader,
    LeaderModel,
    PreviewLeader,
    leader_spec,
)
from v2xplatoon.sim.params import PlatoonParams

__all__ = ["LeaderProcess", "leader_process", "is_memoryless"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LeaderProcess:
    """``l_{k+1} = transition l_k + offset + noise w_k`` (module doc); ``l_k (1 + H,)``."""

    transition: Array
    """``(1 + H, 1 + H)`` = T."""
    offset: Array
    """``(1 + H,)`` = c [m/s^2]."""
    noise: Array
    """``(1 + H,)`` = n [m/s^2], the effect of a standard normal innovation."""
    mean: Array
    """``(1 + H,)`` stationary mean of ``l_k`` [m/s^2] (the start law)."""
    cov: Array
    """``(1 + H, 1 + H)`` stationary covariance of ``l_k`` [m^2/s^4] (the start law)."""
    spec: str
    """The leader model's spec (cache keys, messages)."""

    @property
    def dim(self) -> int:
        """``1 + H``."""
        return int(self.mean.shape[0])

    @property
    def preview(self) -> int:
        """``H``, the planned inputs broadcast."""
        return self.dim - 1


def is_memoryless(leader: LeaderModel | None) -> bool:
    """Whether the references of the i.i.d. leader apply unchanged (an i.i.d. Gaussian
    leader without preview, or none given)."""
    return leader is None or isinstance(leader, GaussianLeader)


def leader_process(
    leader: LeaderModel, params: PlatoonParams, clipped_leader: bool = True
) -> LeaderProcess:
    """The :class:`LeaderProcess` of ``leader``; ``ValueError`` for a model that has none.

    ``clipped_leader``: an i.i.d. leader's moments are those of its clipped input (exact);
    a Gauss-Markov leader's are always the unclipped stationary ones.
    """
    preview, base = 0, leader
    if isinstance(leader, PreviewLeader):
        preview, base = leader.preview, leader.base
    if isinstance(base, GaussianLeader):
        rho = 0.0
        mean, var = leader_moments(params, base.std, base.mean, clipped_leader)
        innovation = math.sqrt(var)
    elif isinstance(base, GaussMarkovLeader):
        rho, mean, var = base.rho, 0.0, base.std**2
        innovation = math.sqrt(1.0 - rho * rho) * base.std
    else:
        raise ValueError(
            f"leader {leader_spec(leader)}: has no exact reference (its inputs are not a "
            "linear-Gaussian process); use an iid or gauss-markov leader"
        )
    dim = 1 + preview
    transition = np.eye(dim, k=1)
    transition[-1, -1] = rho
    offset = np.zeros(dim)
    offset[-1] = (1.0 - rho) * mean
    noise = np.zeros(dim)
    noise[-1] = innovation
    lags = np.abs(np.subtract.outer(np.arange(dim), np.arange(dim)))
    cov = var * rho**lags if rho else var * np.eye(dim)
    return LeaderProcess(transition, offset, noise, np.full(dim, mean), cov, leader_spec(leader))
