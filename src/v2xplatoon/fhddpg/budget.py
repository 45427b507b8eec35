"""The adaptive per-step budget of FH-DDPG: when a member has trained a step enough
(``FHDDPGConfig.budget="adaptive"``, docs/fhddpg.md §16).

Every ``budget_check_every`` updates each member still training is checked on the
step's held-out batch, transitions drawn like its training ones from a stream of
their own (:func:`~.members.budget_rng`), which no update ever sees:

* the held-out TD error ``mean (Q_k(s, a) - y)^2``: ``y`` is frozen within the step
  (the targets come from the trained step ``k+1``), so it is a validation loss of the
  regression the critic solves; it has *stopped falling* when ``budget_patience``
  checks in a row came within ``budget_td_tol`` (relative) of its best so far;
* the actor's actions ``mu_k(s)`` on the batch's start states (the probe set): *steady*
  when their RMS change from the check before stayed below ``budget_action_tol``
  [m/s^2] at ``budget_patience`` checks in a row.

A member stops after at least ``budget_min_updates`` updates once ``budget_criterion``
(``td``, ``actions`` or ``both``) holds, and at the step's ``E`` updates at the latest.
With ``budget_tail = T > 0`` it first trains ``T`` more updates with its own learning
rate decaying on a cosine from the schedule's to 0 (:meth:`StepBudget.lr_weights`), so it
stops with a settled actor, as a fixed-budget member ends its schedule.
Only the step's own transitions enter: no reference controller, no test episode.
:class:`StepBudget` is the bookkeeping; the trainer evaluates the networks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.fhddpg.config import FHDDPGConfig

__all__ = ["StepBudget", "td_falling", "action_change"]

Array = NDArray[np.float64]


def td_falling(td: Array, best: Array, tol: float) -> Array:
    """``(A,)`` whether held-out TD errors ``td (A,)`` fell more than ``tol`` (relative)
    below the best ones so far ``best (A,)`` (``inf`` before the first check)."""
    return np.asarray(td < best * (1.0 - tol))


def action_change(actions: Array, before: Array) -> Array:
    """``(A,)`` RMS over the probe states of ``actions - before``, both ``(A, P)`` [m/s^2]."""
    return np.sqrt(np.mean(np.square(actions - before), axis=1))


class StepBudget:
    """Which of ``members`` ensemble members still train one step, and the updates each used.

    Parameters
    ----------
    config : the run's config (its ``budget_*`` fields).
    members : ensemble size R.
    max_updates : the step's ``E``.
    """

    def __init__(self, config: FHDDPGConfig, members: int, max_updates: int) -> None:
        self.config, self.max_updates = config, max_updates
        self.min_updates = min(config.budget_min_updates, max_updates)
        self.updates = np.full(members, max_updates, dtype=np.int64)
        """``(R,)`` updates each member used (``max_updates`` until it stops)."""
        self.active: list[int] = list(range(members))
        """Members still training, ascending."""
        self._best = np.full(members, np.inf)
        self._stalled = np.zeros(members, dtype=np.int64)
        self._steady = np.zeros(members, dtype=np.int64)
        self._actions: Array | None = None  # (R, P) probe actions at the last check
        self.tail_start = np.full(members, -1, dtype=np.int64)
        """``(R,)`` update at which each member's tail began (``-1``: not in its tail)."""

    def due(self, done: int) -> bool:
        """Whether a check falls after ``done`` updates (also before the first, ``done = 0``,
        for the baselines; never at ``max_updates``, where every member stops anyway)."""
        return done < self.max_updates and done % self.config.budget_check_every == 0

    def check(self, done: int, td: Array, actions: Array) -> list[int]:
        """Record a check of the :attr:`active` members after ``done`` updates; return the
        members that stop now (removed from :attr:`active`, their :attr:`updates` set).

        ``td (A,)`` held-out TD errors and ``actions (A, P)`` probe actions [m/s^2] of the
        active members, in their order.
        """
        cfg, rows = self.config, np.asarray(self.active)
        td = np.asarray(td, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        falling = td_falling(td, self._best[rows], cfg.budget_td_tol)
        self._best[rows] = np.minimum(self._best[rows], td)
        first = self._actions is None
        if self._actions is None:
            self._actions = np.zeros((len(self.updates), actions.shape[1]))
        else:
            steady = action_change(actions, self._actions[rows]) < cfg.budget_action_tol
            self._steady[rows] = np.where(steady, self._steady[rows] + 1, 0)
            self._stalled[rows] = np.where(falling, 0, self._stalled[rows] + 1)
        self._actions[rows] = actions
        if first or done < self.min_updates:
            return []
        td_done = self._stalled[rows] >= cfg.budget_patience
        actions_done = self._steady[rows] >= cfg.budget_patience
        stop = {"td": td_done, "actions": actions_done, "both": td_done & actions_done}
        met = rows[stop[cfg.budget_criterion] & (self.tail_start[rows] < 0)]
        if cfg.budget_tail > 0:  # a tail ends at a later update (:meth:`finish`)
            self.tail_start[met] = done
            return []
        stopping = [int(m) for m in met]
        self.stop(stopping, done)
        return stopping

    def lr_weights(self, done: int) -> Array | None:
        """``(A,)`` factor on the schedule's learning rate of each :attr:`active` member for
        the update after ``done`` ones: 1, or within its tail ``0.5 (1 + cos(pi j / T))``
        after ``j`` of its ``T`` updates; ``None`` while no member is in its tail."""
        start = self.tail_start[self.active]
        if not (start >= 0).any():
            return None
        into = np.clip(done - start, 0, self.config.budget_tail)
        tail = 0.5 * (1.0 + np.cos(np.pi * into / self.config.budget_tail))
        return np.where(start >= 0, tail, 1.0)

    def finish(self, done: int) -> list[int]:
        """Stop the :attr:`active` members whose tail has ended after ``done`` updates;
        return them."""
        tail, start = self.config.budget_tail, self.tail_start
        ended = [m for m in self.active if start[m] >= 0 and done - start[m] >= tail]
        self.stop(ended, done)
        return ended

    def stop(self, members: Sequence[int], done: int) -> None:
        """Stop ``members`` after ``done`` updates."""
        for m in members:
            self.updates[m] = done
        self.active = [m for m in self.active if m not in set(members)]
