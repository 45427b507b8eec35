"""Batched-ensemble FH-DDPG trainer (SPEC §4; issue 3 items 1-2).

FH-DDPG trains one actor ``mu_k`` and one critic ``Q_k`` per decision step by
backward induction. Step ``K-1`` is myopic (``mu_{K-1} = 0``, ``Q_{K-1} = r``).
For ``k = K-2 .. 0`` the networks restart from the run's initial weights (or
from step ``k+1`` with ``weight_transfer``), the targets are frozen to the
trained step ``k+1`` (gamma = 1, no soft update) and "DDPG-FT" runs ``E``
episodes; one episode = one transition from a start state swept from the box::

    s = observe(sample_start(box), u_0,k, k)      a = clip(mu_k(s) + OU)
    s', r = advance(s, a, k); observe(s', u_0,k+1, k+1)
    y = r + Q_k+1(s', mu_k+1(s'))                  (k+1 = K-1: y = r + r(s', 0))
    one critic step on (y - Q_k(s, a))^2, one actor step on -Q_k(s, mu_k(s))

``R`` members - ``(VehicleTask, seed)`` pairs, possibly of different SSDPs -
train as one ensemble: stacked weights, narrower observations zero-padded, and
one Adam per network kind over the stacked parameters (Adam is elementwise and
the ensemble loss is the sum of the members' losses, so every member gets
exactly its own update). All randomness of step ``k`` of a member comes from
``SeedSequence(seed, spawn_key=(1, k))`` and its initial weights from
``SeedSequence(seed, spawn_key=(0,))``, so a member trains the same alone or in
any ensemble, and resuming at step ``k`` equals the uninterrupted run.

Because the targets are frozen within a step, ``y`` is computed once when a
transition is generated (the same number a per-update target would give).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from v2xplatoon.fhddpg.batch_env import Group, group_members
from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, Layers, draw_mlp
from v2xplatoon.fhddpg.policy import FHDDPGPolicy
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.sim.state import SimState, map_arrays
from v2xplatoon.sim.task import StartBox, VehicleTask

__all__ = [
    "Member",
    "StepMetrics",
    "FHDDPGTrainer",
    "ProgressFn",
    "EvalHook",
    "step_seed",
    "input_scale",
]

Array = NDArray[np.float64]
ProgressFn = Callable[[int, int], None]
"""``progress(k, episode)`` after every episode (1-based) of step ``k``; keep it cheap."""
EvalHook = Callable[[int, Sequence[FHDDPGPolicy]], None]
"""``hook(episode, policies)`` every ``eval_every`` episodes of step 0, one policy per member
(current step-0 actor, trained later steps; the policies share the trainer's memory)."""

_TAG_INIT, _TAG_STEP = 0, 1
_CHUNK_ROWS = 4096
"""Transitions (x target samples) drawn per chunk; fixed so draws never depend on R."""


@dataclass(frozen=True)
class Member:
    """One independent run inside an ensemble: a task and its seed."""

    task: VehicleTask
    seed: int


@dataclass(frozen=True)
class StepMetrics:
    """Training statistics of one step, per member, averaged over its last tenth of episodes."""

    k: int
    """Decision step."""
    episodes: int
    """Episodes trained (E)."""
    seconds: float
    """Wall time of the step [s] (whole ensemble)."""
    critic_loss: tuple[float, ...]
    """Critic regression loss (in scaled-return units squared for ``mse``)."""
    actor_objective: tuple[float, ...]
    """Mean ``Q_k(s, mu_k(s))`` on the actor's batches."""
    q_mean: tuple[float, ...]
    """Mean ``Q_k(s, a)`` on the critic's batches."""

    def rows(self) -> list[dict[str, Any]]:
        """One dict per member, ready for a CSV writer."""
        return [
            {
                "member": m,
                "k": self.k,
                "episodes": self.episodes,
                "seconds": self.seconds,
                "critic_loss": c,
                "actor_objective": a,
                "q_mean": q,
            }
            for m, (c, a, q) in enumerate(
                zip(self.critic_loss, self.actor_objective, self.q_mean, strict=True)
            )
        ]


def step_seed(seed: int, k: int) -> np.random.SeedSequence:
    """The seed sequence of all randomness of step ``k`` of a member with ``seed``."""
    return np.random.SeedSequence(seed, spawn_key=(_TAG_STEP, k))


def _init_generator(seed: int) -> torch.Generator:
    state = np.random.SeedSequence(seed, spawn_key=(_TAG_INIT,)).generate_state(1, np.uint64)
    return torch.Generator().manual_seed(int(state[0]) & (2**63 - 1))


def input_scale(task: VehicleTask, box: StartBox) -> Array:
    """``(dim,)`` factors mapping each observation column to about [-1, 1] (box half-widths)."""
    p = task.params
    acc = box.acc if box.acc is not None else (p.acc_min, p.acc_max)
    half = {"e_p": box.spacing_error, "e_v": box.speed_error, "acc": acc, "u": (p.u_min, p.u_max)}
    cols = task.ssdp.columns(task.vehicle, p.n_vehicles)
    return np.array([1.0 / max(abs(half[q][0]), abs(half[q][1]), 1e-12) for _, q in cols])


@dataclass
class _Chunk:
    """Pre-drawn randomness and start observations of ``n`` consecutive episodes."""

    n: int
    states: list[SimState]
    """Per group: start states, rows ``(episode, member, sample)``."""
    inputs: list[Array]
    """Per group: inputs ``u (rows, N)`` after the predecessors decided."""
    obs: Tensor
    """``(n, R, T, D)`` padded start observations on the device."""
    leader_next: Array
    """``(n, R, M, T)`` the leader's next inputs for the targets."""
    noise: Array
    """``(n, R, T)``: exploration noise (``ou``) or the actions themselves (``uniform``)."""
    minibatch: Array | None
    """``(n, R, critic_updates, B)`` uniforms in [0, 1) for replay minibatch indices."""


class FHDDPGTrainer:
    """Trains FH-DDPG for an ensemble of members that share the horizon ``K``.

    Parameters
    ----------
    members : sequence of :class:`Member` or ``(VehicleTask, seed)`` pairs.
    config : hyper-parameters shared by all members.

    A runner trains steps ``K-2 .. 0`` with :meth:`train_step` (or all of them
    with :meth:`train`), checkpoints each finished step with
    :meth:`get_step_state` and resumes by :meth:`set_step_state` of every
    finished step in a new trainer built with the same members and config.
    """

    def __init__(
        self, members: Sequence[Member | tuple[VehicleTask, int]], config: FHDDPGConfig
    ) -> None:
        self.members = [m if isinstance(m, Member) else Member(*m) for m in members]
        if not self.members:
            raise ValueError("members: needs at least one (task, seed) pair")
        for i, m in enumerate(self.members):
            if not isinstance(m.seed, int | np.integer) or isinstance(m.seed, bool) or m.seed < 0:
                raise ValueError(f"members[{i}].seed: must be an integer >= 0, got {m.seed!r}")
        horizons = {m.task.params.horizon for m in self.members}
        if len(horizons) != 1:
            raise ValueError(f"members: all tasks must share the horizon K, got {sorted(horizons)}")
        self.config = config
        self.horizon: int = horizons.pop()
        if config.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("FHDDPGConfig.device: 'cuda' requested but CUDA is not available")
        self.device = torch.device(config.device)
        self.obs_dims = [m.task.obs_dim for m in self.members]
        self.width = max(self.obs_dims)
        self.groups: list[Group] = group_members([m.task for m in self.members])
        self._bounds = np.array([[m.task.params.u_min, m.task.params.u_max] for m in self.members])
        self._build_networks()
        self._loaded: dict[int, set[int]] = {}  # step -> members trained or loaded there

    # --- set-up ---------------------------------------------------------------------------
    def _build_networks(self) -> None:
        cfg, r, dev = self.config, len(self.members), self.device
        in_scale = a_scale = None
        if cfg.normalize_inputs:
            s = np.zeros((r, 1, self.width))
            for i, m in enumerate(self.members):
                s[i, 0, : self.obs_dims[i]] = input_scale(m.task, cfg.box)
            in_scale = torch.tensor(s, dtype=torch.float32)
            a_scale = torch.tensor(1.0 / np.abs(self._bounds).max(axis=1), dtype=torch.float32)
            a_scale = a_scale.view(-1, 1, 1)
        self._in_scale, self._a_scale = in_scale, a_scale
        u_max = self._bounds[:, 1].tolist()

        def make_actor() -> EnsembleActor:
            return EnsembleActor(self.obs_dims, cfg.actor_hidden, u_max, in_scale, dev)

        def make_critic() -> EnsembleCritic:
            return EnsembleCritic(self.obs_dims, cfg.critic_hidden, in_scale, a_scale, dev)

        self.actor, self.critic = make_actor(), make_critic()
        self._target_actor, self._target_critic = make_actor(), make_critic()
        self._engine = EnsembleUpdate(
            self.actor,
            self.critic,
            self._target_actor,
            self._target_critic,
            cfg.lr_actor,
            cfg.lr_critic,
            bf16=cfg.dtype == "bfloat16",
            huber_delta=cfg.huber_delta if cfg.critic_loss == "huber" else None,
        )
        for i, m in enumerate(self.members):  # initial weights: drawn once per run
            gen = _init_generator(int(m.seed))
            self.actor.load_member(
                i, draw_mlp(gen, self.actor.true_fan_ins(i), self.actor.widths())
            )
            self.critic.load_member(
                i, draw_mlp(gen, self.critic.true_fan_ins(i), self.critic.widths())
            )
        self._initial = {name: t.detach().clone() for name, t in self._named_params()}
        steps = max(self.horizon - 1, 0)
        self._store = {
            name: torch.zeros((r, steps, *t.shape[1:])) for name, t in self._named_params()
        }

    def _named_params(self) -> Iterator[tuple[str, Tensor]]:
        for kind, net in (("actor", self.actor), ("critic", self.critic)):
            for i, (w, b) in enumerate(net.stacked()):
                yield f"{kind}.{i}.weight", w
                yield f"{kind}.{i}.bias", b

    # --- step state (checkpointing) -----------------------------------------------------
    @property
    def trained_steps(self) -> list[int]:
        """Steps trained (or loaded for every member) so far, ascending."""
        return sorted(k for k, done in self._loaded.items() if len(done) == len(self.members))

    @property
    def pending_steps(self) -> list[int]:
        """Steps still to train, in training order (``K-2`` down to 0)."""
        done = set(self.trained_steps)
        return [k for k in range(self.horizon - 2, -1, -1) if k not in done]

    def get_step_state(self, k: int, member: int | None = None) -> dict[str, Tensor]:
        """Weights at trained step ``k``: name -> CPU tensor.

        With ``member=None`` the ensemble's stacked tensors ``(R, ...)`` (padded layout);
        with a member index that member's own unpadded tensors (no ``R`` axis), which do
        not depend on the ensemble it was trained in.
        """
        if k not in self.trained_steps:
            raise ValueError(f"k: step {k} is not trained; trained: {self.trained_steps}")
        if member is None:
            return {name: t[:, k].clone() for name, t in self._store.items()}
        self._check_member(member)
        d = self.obs_dims[member]
        return {
            name: (t[member, k, :d] if name.endswith(".0.weight") else t[member, k]).clone()
            for name, t in self._store.items()
        }

    def set_step_state(
        self, k: int, state: Mapping[str, Tensor], member: int | None = None
    ) -> None:
        """Install weights of step ``k`` from :meth:`get_step_state` (same ``member`` argument).

        A step counts as trained once every member has it.
        """
        self._check_step(k)
        if set(state) != set(self._store):
            raise ValueError(
                f"step state: keys {sorted(state)} differ from the expected {sorted(self._store)}"
            )
        if member is not None:
            self._check_member(member)
        d = None if member is None else self.obs_dims[member]
        targets = {}
        for name, t in self._store.items():
            dest = t[:, k] if member is None else t[member, k]
            if d is not None and name.endswith(".0.weight"):
                dest = dest[:d]
            got = state[name]
            if not isinstance(got, Tensor) or tuple(got.shape) != tuple(dest.shape):
                shape = tuple(got.shape) if isinstance(got, Tensor) else type(got).__name__
                raise ValueError(
                    f"step state: {name} has shape {shape}, expected "
                    f"{tuple(dest.shape)} (members and config must match)"
                )
            targets[name] = dest
        for name, dest in targets.items():
            dest.copy_(state[name])
        members = range(len(self.members)) if member is None else [member]
        self._loaded.setdefault(k, set()).update(members)

    def _check_member(self, member: int) -> None:
        if not 0 <= member < len(self.members):
            raise ValueError(f"member: must be in 0..{len(self.members) - 1}, got {member}")

    def _check_step(self, k: int) -> None:
        if not (isinstance(k, int | np.integer) and 0 <= k <= self.horizon - 2):
            raise ValueError(f"k: trainable steps are 0..{self.horizon - 2}, got {k!r}")

    # --- policies -----------------------------------------------------------------------
    def policy(self, member: int, copy: bool = True, critics: bool = True) -> FHDDPGPolicy:
        """The time-indexed policy of ``member`` (all steps must be trained unless ``copy=False``).

        ``copy=False`` returns views of the trainer's storage (cheap, used by the eval hook).
        """
        if copy and self.pending_steps:
            raise ValueError(f"policy: steps {self.pending_steps} are not trained yet")
        m = self.members[member]
        d = self.obs_dims[member]

        def layers(kind: str) -> Layers:
            n = len(self.config.actor_hidden if kind == "actor" else self.config.critic_hidden) + 1
            out: Layers = []
            for i in range(n):
                w = self._store[f"{kind}.{i}.weight"][member]
                b = self._store[f"{kind}.{i}.bias"][member]
                w = w[:, :d] if i == 0 else w
                out.append((w.clone(), b.clone()) if copy else (w, b))
            return out

        scale = None
        if self._in_scale is not None:
            scale = self._in_scale[member, 0, :d].clone()
        a_scale = None if self._a_scale is None else float(self._a_scale[member])
        p = m.task.params
        return FHDDPGPolicy(
            m.task.ssdp,
            m.task.vehicle,
            p.n_vehicles,
            self.horizon,
            layers("actor"),
            layers("critic") if critics else None,
            (p.u_min, p.u_max),
            (p.alpha, p.beta, p.reward_scale),
            scale,
            a_scale,
            self.config.to_dict(),
        )

    def policies(self) -> list[FHDDPGPolicy]:
        """Independent copies of every member's trained policy."""
        return [self.policy(i) for i in range(len(self.members))]

    # --- training -----------------------------------------------------------------------
    def train(
        self,
        progress: ProgressFn | None = None,
        eval_hook: EvalHook | None = None,
        on_step: Callable[[StepMetrics], None] | None = None,
    ) -> list[StepMetrics]:
        """Train every pending step in backward order; ``on_step`` after each (checkpoint there)."""
        out = []
        for k in self.pending_steps:
            metrics = self.train_step(k, progress, eval_hook)
            if on_step is not None:
                on_step(metrics)
            out.append(metrics)
        return out

    def train_step(
        self, k: int, progress: ProgressFn | None = None, eval_hook: EvalHook | None = None
    ) -> StepMetrics:
        """Train step ``k`` of every member; steps ``k+1 .. K-2`` must be trained."""
        self._check_step(k)
        done = set(self.trained_steps)
        missing = [j for j in range(k + 1, self.horizon - 1) if j not in done]
        if missing:
            raise ValueError(
                f"k: step {k} needs steps {missing} trained first (backward induction)"
            )
        cfg = self.config
        start = time.perf_counter()
        self._reset_for_step(k)
        rngs = [np.random.default_rng(step_seed(int(m.seed), k)) for m in self.members]
        r, e_total = len(self.members), cfg.episodes_per_step
        n_c, batch = cfg.critic_updates, cfg.batch_size
        per_ep = 1 if cfg.sampling == "replay" else n_c * batch
        chunk_len = max(1, min(e_total, _CHUNK_ROWS // (per_ep * cfg.target_samples)))
        ou = np.zeros((r, per_ep))
        buffer = self._new_buffer() if cfg.sampling == "replay" else None
        avg_from = e_total - int(round(cfg.average_last * e_total))
        averaged: list[Tensor] | None = None
        window = max(1, e_total // 10)
        sums = torch.zeros(3, r, device=self.device)
        eval_policies = None
        if eval_hook is not None and k == 0:
            eval_policies = [self.policy(i, copy=False, critics=False) for i in range(r)]
        for c0 in range(0, e_total, chunk_len):
            chunk = self._draw_chunk(rngs, min(chunk_len, e_total - c0), per_ep, k)
            if cfg.exploration == "uniform":
                targets_all = self._transitions(chunk, 0, chunk.n, chunk.noise, k)
            else:
                ou = self._ou_noise(chunk.noise, ou)
            for c in range(chunk.n):
                e = c0 + c
                obs = chunk.obs[c]  # (R, T, D)
                if cfg.exploration == "uniform":
                    action_np, target = chunk.noise[c], targets_all[c]
                else:
                    action_np = self._behaviour(obs, chunk.noise[c])
                    target = self._transitions(chunk, c, c + 1, action_np[None], k)[0]
                action = torch.as_tensor(action_np, dtype=torch.float32, device=self.device)
                batches = self._batches(
                    buffer, chunk, c, e, obs, action.unsqueeze(-1), target.unsqueeze(-1)
                )
                lr_factor = self._lr_factor(e)
                stats = self._update(batches, lr_factor)
                if e >= avg_from:
                    averaged = self._average(averaged, e - avg_from + 1)
                if e >= e_total - window:
                    sums += stats
                if progress is not None:
                    progress(k, e + 1)
                if (
                    eval_policies is not None
                    and eval_hook is not None
                    and (e + 1) % cfg.eval_every == 0
                ):
                    self._store_step(0, averaged if e >= avg_from else None)
                    eval_hook(e + 1, eval_policies)
        self._store_step(k, averaged)
        self._loaded[k] = set(range(r))
        means = (sums / window).cpu().double().numpy()
        return StepMetrics(
            k,
            e_total,
            time.perf_counter() - start,
            tuple(means[0].tolist()),
            tuple(means[1].tolist()),
            tuple(means[2].tolist()),
        )

    # --- pieces of a step ---------------------------------------------------------------
    def _reset_for_step(self, k: int) -> None:
        """Initial (or step k+1) weights, fresh Adam states, targets = trained step k+1."""
        cfg = self.config
        transfer = cfg.weight_transfer and k + 1 <= self.horizon - 2
        with torch.no_grad():
            for name, p in self._named_params():
                p.copy_(self._store[name][:, k + 1] if transfer else self._initial[name])
            if k + 1 <= self.horizon - 2:
                for kind, net in (("actor", self._target_actor), ("critic", self._target_critic)):
                    for i, (w, b) in enumerate(net.stacked()):
                        w.copy_(self._store[f"{kind}.{i}.weight"][:, k + 1])
                        b.copy_(self._store[f"{kind}.{i}.bias"][:, k + 1])
        self._engine.reset_optimizers()

    def _store_step(self, k: int, averaged: list[Tensor] | None) -> None:
        with torch.no_grad():
            params = [p for _, p in self._named_params()]
            src = averaged if averaged is not None else params
            for (name, _), t in zip(self._named_params(), src, strict=True):
                self._store[name][:, k] = t.detach().to("cpu", torch.float32)

    def _average(self, averaged: list[Tensor] | None, count: int) -> list[Tensor]:
        params = [p.detach() for _, p in self._named_params()]
        if averaged is None or count == 1:
            return [p.clone() for p in params]
        with torch.no_grad():
            for a, p in zip(averaged, params, strict=True):
                a.lerp_(p, 1.0 / count)
        return averaged

    def _lr_factor(self, episode: int) -> float:
        if self.config.lr_schedule == "constant":
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * episode / self.config.episodes_per_step))

    def _draw_chunk(self, rngs: list[np.random.Generator], n: int, per_ep: int, k: int) -> _Chunk:
        """Draw ``n`` episodes of randomness per member (fixed order) and observe the starts."""
        cfg, r, m_s = self.config, len(self.members), self.config.target_samples
        starts: list[SimState] = []
        lead = np.empty((n, r, per_ep))
        lead_next = np.empty((n, r, m_s, per_ep))
        noise = np.empty((n, r, per_ep))
        minibatch = (
            np.empty((n, r, cfg.critic_updates, cfg.batch_size))
            if cfg.sampling == "replay"
            else None
        )
        for i, (mem, rng) in enumerate(zip(self.members, rngs, strict=True)):
            task = mem.task
            starts.append(task.sample_start(rng, n * per_ep, cfg.box))
            lead[:, i] = task.sample_leader(rng, n * per_ep).reshape(n, per_ep)
            lead_next[:, i] = task.sample_leader(rng, n * m_s * per_ep).reshape(n, m_s, per_ep)
            if cfg.exploration == "uniform":
                lo, hi = self._bounds[i]
                noise[:, i] = rng.uniform(lo, hi, size=(n, per_ep))
            else:
                noise[:, i] = rng.standard_normal((n, per_ep))
            if minibatch is not None:
                minibatch[:, i] = rng.random((n, cfg.critic_updates, cfg.batch_size))
        obs = np.zeros((n, r, per_ep, self.width))
        states, inputs = [], []
        for g in self.groups:
            idx = list(g.members)
            st = _stack_members([starts[i] for i in idx], n, per_ep)
            u, o = g.task.observe(st, lead[:, idx].reshape(-1), k)
            obs[:, idx, :, : o.shape[1]] = o.reshape(n, len(idx), per_ep, -1)
            states.append(st)
            inputs.append(u)
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return _Chunk(n, states, inputs, obs_t, lead_next, noise, minibatch)

    def _ou_noise(self, eps: Array, state: Array) -> Array:
        """Turn ``eps (n, R, T)`` standard normals into OU noise in place; returns the new state."""
        theta, sigma = self.config.ou_theta, self.config.ou_sigma
        x = state
        for c in range(eps.shape[0]):
            x = (1.0 - theta) * x + sigma * eps[c]
            eps[c] = x
        return x.copy()

    def _behaviour(self, obs: Tensor, noise: Array) -> Array:
        """``clip(mu_k(s) + noise)`` as ``(R, T)`` numpy."""
        a = self._engine.act(obs)[..., 0].cpu().double().numpy() + noise
        return np.clip(a, self._bounds[:, :1], self._bounds[:, 1:])

    def _transitions(self, chunk: _Chunk, c0: int, c1: int, actions: Array, k: int) -> Tensor:
        """Simulate episodes ``c0:c1`` with ``actions (c1-c0, R, T)``; targets ``(c1-c0, R, T)``."""
        nc, r, per_ep = c1 - c0, len(self.members), actions.shape[-1]
        m_s = self.config.target_samples
        myopic = k + 1 == self.horizon - 1
        reward = np.empty((nc, r, per_ep))
        next_value = np.zeros((nc, r, per_ep))
        next_obs = None if myopic else np.zeros((r, nc, m_s, per_ep, self.width))
        for g, st, u in zip(self.groups, chunk.states, chunk.inputs, strict=True):
            idx, size = list(g.members), len(g.members) * per_ep
            rows = slice(c0 * size, c1 * size)
            state = map_arrays(lambda f: f[rows], st)  # noqa: B023
            nxt, rew, _ = g.task.advance(state, u[rows], actions[:, idx].reshape(-1), k)
            reward[:, idx] = rew.reshape(nc, len(idx), per_ep)
            lead = chunk.leader_next[c0:c1][:, idx]  # (nc, G, M, T)
            if myopic:  # Q_{K-1}(s', a') = r(s', a'), mu_{K-1} = 0
                u_n, _ = g.task.observe(nxt, lead[:, :, 0].reshape(-1), k + 1)
                _, r_n, _ = g.task.advance(nxt, u_n, np.zeros(nc * size), k + 1)
                next_value[:, idx] = r_n.reshape(nc, len(idx), per_ep)
                continue
            rep = _repeat_rows(nxt, nc, size, m_s)  # rows (episode, sample, member, t)
            _, o = g.task.observe(rep, lead.transpose(0, 2, 1, 3).reshape(-1), k + 1)
            o = o.reshape(nc, m_s, len(idx), per_ep, -1).transpose(2, 0, 1, 3, 4)
            next_obs[idx, ..., : o.shape[-1]] = o  # type: ignore[index]
        y = torch.as_tensor(reward + next_value, dtype=torch.float32, device=self.device)
        if next_obs is not None:
            s2 = torch.as_tensor(
                next_obs.reshape(r, -1, self.width), dtype=torch.float32, device=self.device
            )
            v = self._engine.target_value(s2).view(r, nc, m_s, per_ep).mean(dim=2).transpose(0, 1)
            y = y + v
        return y

    def _new_buffer(self) -> dict[str, Tensor]:
        cap, r = min(self.config.buffer_size, self.config.episodes_per_step), len(self.members)
        z = lambda *s: torch.zeros((r, cap, *s), device=self.device)  # noqa: E731
        return {"obs": z(self.width), "action": z(1), "target": z(1)}

    def _batches(
        self,
        buffer: dict[str, Tensor] | None,
        chunk: _Chunk,
        c: int,
        e: int,
        obs: Tensor,
        action: Tensor,
        target: Tensor,
    ) -> list[tuple[Tensor, ...]]:
        """The ``critic_updates`` minibatches ``(obs (R,B,D), action (R,B,1), y (R,B,1))``."""
        cfg = self.config
        b = cfg.batch_size
        if buffer is None:  # fresh: this episode's transitions, split into batches
            return [
                (
                    obs[:, j * b : (j + 1) * b],
                    action[:, j * b : (j + 1) * b],
                    target[:, j * b : (j + 1) * b],
                )
                for j in range(cfg.critic_updates)
            ]
        cap = buffer["obs"].shape[1]
        pos = e % cap
        buffer["obs"][:, pos] = obs[:, 0]
        buffer["action"][:, pos] = action[:, 0]
        buffer["target"][:, pos] = target[:, 0]
        assert chunk.minibatch is not None
        filled = min(e + 1, cap)
        idx = torch.as_tensor(
            np.floor(chunk.minibatch[c] * filled).astype(np.int64), device=self.device
        )  # (R, n_c, B)
        rows = torch.arange(len(self.members), device=self.device).view(-1, 1)
        return [
            (
                buffer["obs"][rows, idx[:, j]],
                buffer["action"][rows, idx[:, j]],
                buffer["target"][rows, idx[:, j]],
            )
            for j in range(cfg.critic_updates)
        ]

    def _update(self, batches: list[tuple[Tensor, ...]], lr_factor: float) -> Tensor:
        """``critic_updates`` critic steps, then one actor step; returns ``(3, R)`` statistics."""
        self._engine.set_lr_factor(lr_factor)
        for obs, action, target in batches:
            loss, q_mean = self._engine.critic_step(obs, action, target)
        objective = self._engine.actor_step(batches[0][0])
        return torch.stack([loss, objective, q_mean])


def _stack_members(states: list[SimState], n: int, per_ep: int) -> SimState:
    """Member states ``(n*T, ...)`` each -> one state with rows ``(episode, member, t)``."""

    def stack(*parts: Array) -> Array:
        arr = np.stack([p.reshape(n, per_ep, *p.shape[1:]) for p in parts], axis=1)
        return arr.reshape(n * len(parts) * per_ep, *arr.shape[3:])

    return map_arrays(stack, *states)


def _repeat_rows(state: SimState, nc: int, size: int, reps: int) -> SimState:
    """Rows ``(episode, row)`` -> ``(episode, rep, row)``: each episode's block repeated."""
    if reps == 1:
        return state

    def repeat(f: Array) -> Array:
        block = f.reshape(nc, 1, size, *f.shape[1:])
        return np.repeat(block, reps, axis=1).reshape(nc * reps * size, *f.shape[1:])

    return map_arrays(repeat, state)
