"""The transitions of one FH-DDPG step for a whole ensemble (docs/fhddpg.md §3-5, §7).

One DDPG-FT episode of step ``k`` gives every member ``T`` transitions
(``T = 1`` with replay, one minibatch with ``sampling="fresh"``) from start
states swept from the box (or, in pass 2 of ``start_states="rollout"``, from
the roll-outs' box of :mod:`.starts`), through the simulator's coordinated step
(:meth:`VehicleTask.observe` / :meth:`VehicleTask.advance`)::

    s = observe(sample_start(box), u_0,k, k)      a = clip(mu_k(s) + OU) or uniform
    s', r = advance(s, a, k); observe(s', u_0,k+1, k+1)
    y = r + Q_k+1(s', mu_k+1(s'))                  (k+1 = K-1: y = r + r(s', 0))

With ``target_clamp`` the networks of step ``k+1`` see ``s'`` clipped to the range
their own start states were drawn from (:func:`~.starts.obs_bounds`).

Because the targets are frozen within a step, ``y`` is computed once, when the
transition is generated. Randomness is drawn a chunk of episodes at a time
(the chunk length depends on the config only), per member in a fixed order:
start states, ``u_0,k``, ``u_0,k+1``, behaviour noise, minibatch uniforms.
Members of one :class:`~v2xplatoon.fhddpg.members.Group` are simulated in one
call, their rows ordered ``(episode, member, t)``. With ``paired_actions`` rows
``t`` and ``t + T/2`` of an episode share the start state and the leader's inputs
(the second half copied after the draws, so the draws are those of an unpaired run)
and differ in the action only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.fhddpg.members import Ensemble
from v2xplatoon.fhddpg.noise import OUNoise
from v2xplatoon.fhddpg.starts import RolloutBox, box_ranges, obs_bounds
from v2xplatoon.sim.state import SimState, map_arrays

__all__ = ["Chunk", "Episode", "Sampler"]

Array = NDArray[np.float64]
Net = Callable[[Tensor], Tensor]
"""Stacked observations ``(R, B, D)`` -> ``(R, B, 1)`` (an actor, or ``Q'(s', mu'(s'))``)."""

_CHUNK_ROWS = 4096
"""Transitions drawn per chunk; fixed so the draws never depend on R."""


@dataclass(frozen=True)
class Chunk:
    """Pre-drawn randomness and start observations of ``n`` consecutive episodes."""

    n: int
    states: list[SimState]
    """Per group: start states, rows ``(episode, member, t)``."""
    inputs: list[Array]
    """Per group: inputs ``u (rows, N)`` after the predecessors decided at ``k``."""
    obs: Tensor
    """``(n, R, T, D)`` padded start observations on the training device."""
    leader_next: Array
    """``(n, R, T)`` the leader's inputs ``u_0,k+1`` [m/s^2] for the targets."""
    noise: Array
    """``(n, R, T)``: standard normals (``ou``) or the actions themselves (``uniform``)."""
    minibatch: Array | None
    """``(n, R, B)`` uniforms in [0, 1) for the replay minibatch rows (replay only)."""
    plan_next: Array | None = None
    """``(n, R, T, H)`` the leader's plan ``u_0,k+2..k+H+1`` at step ``k+1`` [m/s^2] for the
    targets, under a leader broadcasting ``H`` planned inputs; ``None`` without a preview."""


class Episode(NamedTuple):
    """One episode's transitions of every member, on the training device."""

    obs: Tensor
    """``(R, T, D)`` padded observations ``s``."""
    action: Tensor
    """``(R, T, 1)`` behaviour actions [m/s^2] (clipped)."""
    target: Tensor
    """``(R, T, 1)`` critic targets ``y``."""
    minibatch: Array | None
    """``(R, B)`` uniforms for the replay minibatch rows (replay only)."""


class Sampler:
    """Draws and simulates the episodes of FH-DDPG steps for ``ensemble`` under ``config``."""

    def __init__(self, ensemble: Ensemble, config: FHDDPGConfig, device: torch.device) -> None:
        self.ensemble, self.config, self.device = ensemble, config, device
        self.per_episode = 1 if config.sampling == "replay" else config.batch_size
        """Transitions T per member and episode."""
        self._start_boxes: Sequence[RolloutBox] | None = None
        self._bounds: dict[int, tuple[Tensor, Tensor]] = {}  # step -> next_bounds(step)
        self._subsets: dict[tuple[int, ...], Sampler] = {}  # members -> subset(members)

    @property
    def start_boxes(self) -> Sequence[RolloutBox] | None:
        """Per member, the box start states are drawn from instead of ``config.box``
        (pass 2 of ``start_states="rollout"``, and pass 1 with ``rollout_others="joint"``;
        :mod:`.starts`)."""
        return self._start_boxes

    @start_boxes.setter
    def start_boxes(self, boxes: Sequence[RolloutBox] | None) -> None:
        self._start_boxes = boxes
        self._bounds = {}  # the ranges of the start states changed
        self._subsets = {}

    def subset(self, rows: Sequence[int]) -> Sampler:
        """The sampler of members ``rows`` (ascending) alone (:meth:`Ensemble.subset`): a
        member's draws and transitions are those it gets here, so members that stopped
        training (``budget="adaptive"``) are neither drawn for nor simulated."""
        key = tuple(int(i) for i in rows)
        if key not in self._subsets:
            sub = Sampler(self.ensemble.subset(key), self.config, self.device)
            if self._start_boxes is not None:
                sub.start_boxes = [self._start_boxes[i] for i in key]
            self._subsets[key] = sub
        return self._subsets[key]

    def _restrict(self, chunk: Chunk, positions: Sequence[int]) -> tuple[Sampler, Chunk]:
        """``chunk`` (drawn by this sampler) cut to its members ``positions`` (ascending), and
        the sampler of those members (:meth:`subset`)."""
        sub = self.subset(positions)
        n, per_ep = chunk.n, chunk.obs.shape[2]
        old = {m: (g, g.members.index(m)) for g in self.ensemble.groups for m in g.members}
        where = {id(g): i for i, g in enumerate(self.ensemble.groups)}
        states, inputs = [], []
        for g in sub.ensemble.groups:
            kept = [positions[j] for j in g.members]
            group = old[kept[0]][0]
            local = np.array([old[m][1] for m in kept])
            size = len(group.members)
            rows = (
                np.arange(n)[:, None, None] * size * per_ep
                + local[None, :, None] * per_ep
                + np.arange(per_ep)[None, None, :]
            ).reshape(-1)
            i = where[id(group)]
            states.append(map_arrays(lambda f: f[rows], chunk.states[i]))  # noqa: B023
            inputs.append(chunk.inputs[i][rows])
        cols = list(positions)
        idx = torch.as_tensor(cols, dtype=torch.long, device=chunk.obs.device)
        cut = Chunk(
            n,
            states,
            inputs,
            chunk.obs.index_select(1, idx),
            chunk.leader_next[:, cols],
            chunk.noise[:, cols],
            None if chunk.minibatch is None else chunk.minibatch[:, cols],
            None if chunk.plan_next is None else chunk.plan_next[:, cols],
        )
        return sub, cut

    def next_bounds(self, k: int) -> tuple[Tensor, Tensor]:
        """``(lo, hi)``, each ``(R, 1, D)``: the range of step ``k``'s start observations
        per member and column (padding unbounded), for ``target_clamp``."""
        if k not in self._bounds:
            ens, box, boxes = self.ensemble, self.config.box, self.start_boxes
            lo = np.full((len(ens), 1, ens.width), -np.inf)
            hi = np.full((len(ens), 1, ens.width), np.inf)
            for i, m in enumerate(ens.members):
                ranges = (
                    box_ranges(m.task, box) if boxes is None else boxes[i].ranges(m.task, box, k)
                )
                lo_i, hi_i = obs_bounds(m.task, ranges)
                lo[i, 0, : lo_i.size], hi[i, 0, : hi_i.size] = lo_i, hi_i
            self._bounds[k] = tuple(  # type: ignore[assignment]
                torch.as_tensor(b, dtype=torch.float32, device=self.device) for b in (lo, hi)
            )
        return self._bounds[k]

    def episodes(
        self,
        rngs: Sequence[np.random.Generator],
        k: int,
        actor: Net,
        target_value: Net,
        total: int | None = None,
        active: Callable[[], Sequence[int]] | None = None,
    ) -> Iterator[Episode]:
        """The ``total`` (default ``episodes_per_step``) episodes of step ``k`` from ``rngs``.

        Lazy: with OU exploration the behaviour action of episode ``e`` is taken by
        ``actor`` when the episode is requested, i.e. after the updates of episodes ``< e``.
        ``active()`` (default: every member), asked before every episode, lists the members
        still training (ascending; ``budget="adaptive"``): an episode holds their rows only,
        ``actor`` and ``target_value`` see theirs only, and from the next chunk on the others
        are neither drawn for nor simulated. Every member's draws stay those of a run in
        which all train, so when a member stops does not change the others' transitions.
        """
        cfg, everyone = self.config, tuple(range(len(self.ensemble)))
        self._subsets.clear()  # the member sets of the step before are done with
        e_total = cfg.episodes_per_step if total is None else total
        chunk_len = max(1, min(e_total, _CHUNK_ROWS // self.per_episode))
        ou = OUNoise(cfg.ou_theta, cfg.ou_sigma, (len(self.ensemble), self.per_episode))

        def members_now() -> tuple[int, ...]:
            return everyone if active is None else tuple(active())

        for first in range(0, e_total, chunk_len):
            members = members_now()
            if not members:
                return
            sampler = self if members == everyone else self.subset(members)
            chunk = sampler.draw([rngs[i] for i in members], min(chunk_len, e_total - first), k)
            if cfg.exploration == "uniform":  # actions known up front: simulate the chunk at once
                targets = sampler.targets(chunk, slice(0, chunk.n), chunk.noise, k, target_value)
                for c in range(chunk.n):
                    now = members_now()
                    if now != members:  # members stopped within the chunk: drop their rows
                        if not now:
                            return
                        pos = [members.index(m) for m in now]
                        sampler, chunk = sampler._restrict(chunk, pos)
                        targets, members = targets[:, pos], now
                    yield sampler._episode(chunk, c, chunk.noise[c], targets[c])
                continue
            if members == everyone:
                noise = ou.path(chunk.noise)
            else:  # each member's OU path continues on its own draws
                part = OUNoise(cfg.ou_theta, cfg.ou_sigma, (len(members), self.per_episode))
                part.state = ou.state[list(members)]
                noise = part.path(chunk.noise)
                ou.state[list(members)] = part.state
            for c in range(chunk.n):
                now = members_now()
                if now != members:
                    if not now:
                        return
                    pos = [members.index(m) for m in now]
                    sampler, chunk = sampler._restrict(chunk, pos)
                    noise, members = noise[:, pos], now
                action = sampler.behaviour(actor(chunk.obs[c]), noise[c])
                target = sampler.targets(chunk, slice(c, c + 1), action[None], k, target_value)
                yield sampler._episode(chunk, c, action, target[0])

    def behaviour(self, mu: Tensor, noise: Array) -> Array:
        """``clip(mu_k(s) + noise)`` as ``(R, T)`` numpy from actions ``mu (R, T, 1)``."""
        a = mu[..., 0].cpu().double().numpy() + noise
        return np.clip(a, self.ensemble.bounds[:, :1], self.ensemble.bounds[:, 1:])

    def _episode(self, chunk: Chunk, c: int, action: Array, target: Tensor) -> Episode:
        act = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        minibatch = None if chunk.minibatch is None else chunk.minibatch[c]
        return Episode(chunk.obs[c], act.unsqueeze(-1), target.unsqueeze(-1), minibatch)

    def target_batch(
        self,
        rngs: Sequence[np.random.Generator],
        k: int,
        samples: int,
        actor: Net,
        target_value: Net,
    ) -> Tensor:
        """``(R, samples)`` targets ``y`` of one batch of ``samples`` behaviour transitions.

        Drawn like an episode with ``T = samples`` (its own ``rngs``); with OU exploration the
        action is ``clip(mu_k(s) + ou_sigma * z)``, the OU process's stationary spread.
        """
        return self.transition_batch(rngs, k, samples, actor, target_value).target[..., 0]

    def transition_batch(
        self,
        rngs: Sequence[np.random.Generator],
        k: int,
        samples: int,
        actor: Net,
        target_value: Net,
    ) -> Episode:
        """One batch of ``samples`` behaviour transitions per member, drawn as
        :meth:`target_batch` draws them: observations ``(R, samples, D)``, actions and
        targets ``(R, samples, 1)`` (``minibatch`` ``None``)."""
        chunk = self.draw(rngs, 1, k, samples)
        actions = chunk.noise
        if self.config.exploration == "ou":
            actions = self.behaviour(actor(chunk.obs[0]), self.config.ou_sigma * chunk.noise[0])
            actions = actions[None]
        target = self.targets(chunk, slice(0, 1), actions, k, target_value)[0]
        act = torch.as_tensor(actions[0], dtype=torch.float32, device=self.device)
        return Episode(chunk.obs[0], act.unsqueeze(-1), target.unsqueeze(-1), None)

    def draw(
        self, rngs: Sequence[np.random.Generator], n: int, k: int, per_episode: int | None = None
    ) -> Chunk:
        """Draw ``n`` episodes of randomness per member (fixed order) and observe the starts.

        ``per_episode`` overrides the transitions ``T`` per member and episode.
        """
        cfg, ens = self.config, self.ensemble
        per_ep = self.per_episode if per_episode is None else per_episode
        r, preview = len(ens), ens.members[0].task.preview  # one leader model per run
        starts: list[SimState] = []
        lead, lead_next, noise = (np.empty((n, r, per_ep)) for _ in range(3))
        minibatch = np.empty((n, r, cfg.batch_size)) if cfg.sampling == "replay" else None
        plan_next = np.empty((n, r, per_ep, preview)) if preview else None
        for i, (member, rng) in enumerate(zip(ens.members, rngs, strict=True)):
            task = member.task
            box = None if self.start_boxes is None else self.start_boxes[i]
            if box is not None and box.leader is not None:  # the leader of each start's roll-out
                width = preview + 2
                state, window = box.sample_with_leader(task, rng, n * per_ep, cfg.box, k, width)
            else:
                if box is None:
                    state = task.sample_start(rng, n * per_ep, cfg.box)
                else:
                    state = box.sample(task, rng, n * per_ep, cfg.box, k)
                if preview:  # the step's input, its plan and the next step's, one window
                    window = task.sample_leader_window(rng, n * per_ep)
                else:
                    window = np.stack(task.sample_leader_pair(rng, n * per_ep), axis=1)
            now, after = window[:, 0], window[:, 1]
            if preview:
                state = state._replace(leader_plan=window[:, 1 : preview + 1])
                plan_next[:, i] = window[:, 2:].reshape(n, per_ep, preview)  # type: ignore[index]
            starts.append(state)
            lead[:, i], lead_next[:, i] = now.reshape(n, per_ep), after.reshape(n, per_ep)
            if cfg.paired_actions:  # drawn as unpaired, then each pair's second row copied
                starts[-1] = map_arrays(lambda a: _paired(a, n), starts[-1])
                for drawn in (lead, lead_next, *([] if plan_next is None else [plan_next])):
                    rows = drawn[:, i].reshape(n * per_ep, *drawn.shape[3:])
                    drawn[:, i] = _paired(rows, n).reshape(drawn[:, i].shape)
            if cfg.exploration == "uniform":
                lo, hi = ens.bounds[i]
                noise[:, i] = rng.uniform(lo, hi, size=(n, per_ep))
            else:
                noise[:, i] = rng.standard_normal((n, per_ep))
            if minibatch is not None:
                minibatch[:, i] = rng.random((n, cfg.batch_size))
        obs = np.zeros((n, r, per_ep, ens.width))
        states, inputs = [], []
        for g in ens.groups:
            idx = list(g.members)
            state = _stack_members([starts[i] for i in idx], n, per_ep)
            u, o = g.task.observe(state, lead[:, idx].reshape(-1), k)
            obs[:, idx, :, : o.shape[1]] = o.reshape(n, len(idx), per_ep, -1)
            states.append(state)
            inputs.append(u)
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return Chunk(n, states, inputs, obs_t, lead_next, noise, minibatch, plan_next)

    def targets(
        self, chunk: Chunk, episodes: slice, actions: Array, k: int, target_value: Net
    ) -> Tensor:
        """Simulate ``episodes`` of ``chunk`` with ``actions (n, R, T)``; targets ``y (n, R, T)``.

        ``target_value`` is ``Q_k+1(s', mu_k+1(s'))``; it is not called when step
        ``k+1 = K-1`` is the myopic one (docs/fhddpg.md §2).
        """
        ens = self.ensemble
        c0, c1 = episodes.start, episodes.stop
        n, r, per_ep = c1 - c0, len(ens), actions.shape[-1]
        myopic = k + 1 == ens.horizon - 1
        reward = np.empty((n, r, per_ep))
        last_reward = np.zeros((n, r, per_ep))  # r(s', 0) when k+1 = K-1
        next_obs = None if myopic else np.zeros((r, n, per_ep, ens.width))
        for g, start, u in zip(ens.groups, chunk.states, chunk.inputs, strict=True):
            idx, size = list(g.members), len(g.members) * per_ep
            rows = slice(c0 * size, c1 * size)
            state = map_arrays(lambda f: f[rows], start)  # noqa: B023
            nxt, rew, _ = g.task.advance(state, u[rows], actions[:, idx].reshape(-1), k)
            if chunk.plan_next is not None:  # the state at k+1 carries the plan of k+1
                plan = chunk.plan_next[c0:c1][:, idx]
                nxt = nxt._replace(leader_plan=plan.reshape(-1, plan.shape[-1]))
            reward[:, idx] = rew.reshape(n, len(idx), per_ep)
            u_next, o = g.task.observe(nxt, chunk.leader_next[c0:c1][:, idx].reshape(-1), k + 1)
            if next_obs is None:  # Q_K-1(s', a') = r(s', a') and mu_K-1 = 0
                _, r_next, _ = g.task.advance(nxt, u_next, np.zeros(n * size), k + 1)
                last_reward[:, idx] = r_next.reshape(n, len(idx), per_ep)
            else:
                o = o.reshape(n, len(idx), per_ep, -1).transpose(1, 0, 2, 3)
                next_obs[idx, ..., : o.shape[-1]] = o
        y = torch.as_tensor(reward + last_reward, dtype=torch.float32, device=self.device)
        if next_obs is not None:
            s2 = torch.as_tensor(
                next_obs.reshape(r, -1, ens.width), dtype=torch.float32, device=self.device
            )
            if self.config.target_clamp:
                lo, hi = self.next_bounds(k + 1)
                s2 = torch.minimum(torch.maximum(s2, lo), hi)
            y = y + target_value(s2).view(r, n, per_ep).transpose(0, 1)
        return y


def _paired(rows: Array, n: int) -> Array:
    """``rows (n * T, ...)`` of ``n`` episodes of ``T`` rows each, with each episode's rows
    ``T/2 ..`` copied from its rows ``.. T/2`` (paired actions)."""
    out = rows.reshape(n, -1, *rows.shape[1:]).copy()
    half = out.shape[1] // 2
    out[:, half:] = out[:, :half]
    return out.reshape(rows.shape)


def _stack_members(states: list[SimState], n: int, per_ep: int) -> SimState:
    """Member states ``(n*T, ...)`` each -> one state with rows ``(episode, member, t)``."""

    def stack(*parts: Array) -> Array:
        arr = np.stack([p.reshape(n, per_ep, *p.shape[1:]) for p in parts], axis=1)
        return arr.reshape(n * len(parts) * per_ep, *arr.shape[3:])

    return map_arrays(stack, *states)
