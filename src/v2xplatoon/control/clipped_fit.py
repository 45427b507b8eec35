r"""The best linear time-varying feedback on the *clipped* problem, fitted on episodes.

See docs/leaders.md §5. Where input clipping binds (a predictable leader makes the
followers' feedforward large) the exact optimum of the unclipped problem
(:mod:`~v2xplatoon.control.optimal_linear`) is no longer the best linear feedback of the
system that is simulated. This module fits the gains ``g (K, dim)`` of follower ``i`` on
``M`` simulated episodes of the clipped system (sample-average approximation, common
random numbers), by L-BFGS on the exact gradient of the sample mean (an adjoint through
the clipped roll-out).

Only vehicle ``i``'s own state depends on its gains: its predecessors do not react to it
and its followers do not enter its reward. So the predecessors are simulated once by the
simulator itself (any controllers, trained ones included), and the fit iterates on
``i``'s own errors alone: the recorded episodes and the adjoint of the clipped follower
dynamics are :mod:`~v2xplatoon.control.fitted_linear`'s (:class:`ExogenousEpisodes`,
:func:`~v2xplatoon.control.fitted_linear.cost_and_gradient`), here with the leader's plan
among the recorded columns. The fitting episodes come from their own stream
(:data:`FIT_SEED`), never from a test set.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.control.fitted_linear import (
    ExogenousEpisodes,
    cost_and_gradient,
    exogenous_episodes,
    fit_linear_feedback,
)
from v2xplatoon.control.lqr import LinearController
from v2xplatoon.control.lqr_full import linear_others
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.leader import LeaderModel, leader_preview
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import rollout
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = [
    "FIT_SEED",
    "ClippedProblem",
    "clipped_problem",
    "clipped_cost",
    "ClippedFit",
    "fit_clipped_gains",
    "fitted_linear_controller",
]

Array = NDArray[np.float64]

FIT_SEED = (VALIDATION_SEED, 1)
"""Seed of the fitting episodes, ``numpy.random.default_rng(FIT_SEED)``: a stream of its own,
apart from every test set (``default_rng(seed)`` of one integer)."""


@dataclass(frozen=True)
class ClippedProblem:
    """Follower ``vehicle``'s clipped problem on ``M`` fixed episodes (module doc)."""

    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    episodes: ExogenousEpisodes
    """What ``vehicle`` observes of the others, and its predecessor's acceleration."""


def clipped_problem(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    leader: LeaderModel,
    others: Mapping[int, Any] | None = None,
    episodes: int = 2000,
    seed: Any = FIT_SEED,
) -> ClippedProblem:
    """Simulate the predecessors on ``episodes`` episodes of ``leader`` and build the problem.

    ``others``: controllers of the other followers (any, default clipped LQR(P4)). The SSDP
    may observe the predecessors and the leader's plan, not the followers or ages.
    """
    s = get_ssdp(ssdp)
    n, i, horizon = params.n_vehicles, vehicle, params.horizon
    cols = s.columns(i, n)
    bad = [f"{q}[{j}]" for j, q in cols if j > i or q == "age"]
    if bad:
        raise ValueError(
            f"ssdp {s.name}: the clipped fit observes predecessors and the leader only, not {bad}"
        )
    if not (isinstance(episodes, int) and episodes >= 2):
        raise ValueError(f"episodes: must be an integer >= 2, got {episodes!r}")
    ctrls = dict(linear_others(params, i, others))
    ctrls[i] = LinearController(s, i, np.zeros((1, len(cols))), params.u_min, params.u_max)
    preview = leader_preview(leader)
    inputs = leader.sample(np.random.default_rng(seed), episodes, horizon)
    traj = rollout(params, ctrls, inputs, preview=preview)
    return ClippedProblem(params, i, s, exogenous_episodes(traj, inputs, s, i))


def _cost_and_gradient(prob: ClippedProblem, gains: Array) -> tuple[float, Array]:
    """Mean unscaled cost over the episodes and its gradient ``(K, dim)`` (adjoint)."""
    scale = prob.params.reward_scale
    cost, grad = cost_and_gradient(gains, prob.episodes, prob.params)
    return cost / scale, grad / scale


def clipped_cost(prob: ClippedProblem, gains: Array) -> float:
    """Mean unscaled cost of ``vehicle`` over the problem's episodes under ``gains``
    (clipped, as simulated: :func:`~v2xplatoon.sim.rollout.rollout` gives the same)."""
    return _cost_and_gradient(prob, np.asarray(gains, dtype=np.float64))[0]


@dataclass(frozen=True)
class ClippedFit:
    """Outcome of :func:`fit_clipped_gains`; returns are scaled means over the episodes."""

    gains: Array
    """``(K, dim)`` fitted gains, ``u = clip(-gains[k] @ obs)``."""
    fit_return: float
    """Mean return of ``vehicle`` on the fitting episodes under ``gains``."""
    start_return: float
    """The same under the start gains."""
    iterations: int
    """L-BFGS-B iterations."""
    episodes: int


def fit_clipped_gains(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    leader: LeaderModel,
    others: Mapping[int, Any] | None = None,
    *,
    init: Array | None = None,
    episodes: int = 2000,
    seed: Any = FIT_SEED,
    ridge: float = 1e-3,
    max_iter: int = 300,
) -> ClippedFit:
    """Gains ``(K, dim)`` minimising ``J(g) + ridge ||g - g0||^2`` on the clipped problem.

    ``init`` (``g0``): default the exact optimum of the unclipped problem where the leader
    has a linear-Gaussian law (:func:`~.optimal_linear.optimal_linear_gains` with its
    process; behind the paper's clipped-LQR predecessors where ``others`` holds a nonlinear
    one, e.g. a trained policy), else the LQR gains on ``ssdp``'s columns. ``ridge`` as in the exact
    reference (it keeps gains on near-deterministic columns from growing); the result is
    never worse than ``g0`` on the fitting episodes.
    """
    if not ridge >= 0:
        raise ValueError(f"ridge: must be >= 0, got {ridge}")
    s = get_ssdp(ssdp)
    prob = clipped_problem(params, vehicle, s, leader, others, episodes, seed)
    g0 = _start_gains(params, vehicle, s, leader, others) if init is None else np.array(init)
    g0 = np.asarray(g0, dtype=np.float64)
    scale = params.reward_scale
    fit = fit_linear_feedback(prob.episodes, params, g0, max_iter, ridge, unit=scale)
    d = (fit.gains - g0).ravel()
    j0 = clipped_cost(prob, g0)
    g = fit.gains if clipped_cost(prob, fit.gains) + ridge * float(d @ d) < j0 else g0
    return ClippedFit(g, -scale * clipped_cost(prob, g), -scale * j0, fit.iterations, episodes)


def _start_gains(
    params: PlatoonParams,
    vehicle: int,
    ssdp: SSDP,
    leader: LeaderModel,
    others: Mapping[int, Any] | None,
) -> Array:
    from v2xplatoon.control.leader_process import leader_process
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.control.optimal_linear import optimal_linear_gains

    try:
        process = leader_process(leader, params)
    except ValueError:  # no linear-Gaussian law (drive-cycle segments): start from LQR
        return lqr_controller(params, vehicle, ssdp).gains
    if others and any(getattr(c, "gains", None) is None for c in others.values()):
        others = None  # trained predecessors: start from the optimum behind linear ones
    return optimal_linear_gains(params, vehicle, ssdp, others, process=process).gains


def fitted_linear_controller(
    params: PlatoonParams,
    vehicle: int,
    ssdp: str | SSDP,
    leader: LeaderModel,
    others: Mapping[int, Any] | None = None,
    **options: Any,
) -> LinearController:
    """Clipped linear feedback of ``vehicle`` on ``ssdp`` fitted on the clipped problem."""
    s = get_ssdp(ssdp)
    fit = fit_clipped_gains(params, vehicle, s, leader, others, **options)
    return LinearController(
        s, vehicle, fit.gains, params.u_min, params.u_max, name=f"optimal-linear[{s.name}]"
    )
