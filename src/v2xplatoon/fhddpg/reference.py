"""FH-DDPG in plain PyTorch: the readable reference of the paper's protocol (docs/fhddpg.md).

One run, one network pair per step, autograd and ``torch.optim.Adam``: this file is
the algorithm's specification, top to bottom. The engine (:class:`.FHDDPGTrainer`)
trains ensembles with stacked weights and hand-written gradients; the tests check
that it ends on this file's weights up to float rounding, from the same seed
(``tests/test_reference.py``). It implements the ``paper`` protocol only: swept start
states, OU exploration, a replay buffer per step, no weight transfer; the options of
docs/fhddpg.md §12 are refused.

The parts, one screen each:

1. networks of Table 2 and their initialisation (docs/fhddpg.md §8),
2. the replay buffer of one step (§6),
3. one DDPG-FT update: a critic step, then an actor step (§7),
4. the DDPG-FT training of one step ``k`` (§3; OU noise §5, randomness §10),
5. backward induction over ``k = K-2 .. 0`` (§1) with the myopic last step (§2).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.fhddpg.members import init_generator, step_rng
from v2xplatoon.sim.state import map_arrays
from v2xplatoon.sim.task import VehicleTask

__all__ = [
    "Actor",
    "Critic",
    "init_table2",
    "initial_networks",
    "ReplayBuffer",
    "ddpg_ft_update",
    "train_step",
    "train",
    "check_supported",
]

Array = NDArray[np.float64]
Pair = tuple["Actor", "Critic"]

# --- 1. networks (Table 2) ------------------------------------------------------------------


class Actor(nn.Module):
    """``mu_k(s) = u_max * tanh(MLP(s))``: observation -> relu hidden layers -> 1 [m/s^2]."""

    def __init__(self, obs_dim: int, hidden: Sequence[int], u_max: float) -> None:
        super().__init__()
        ins, outs = [obs_dim, *hidden], [*hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(ins, outs, strict=True))
        self.u_max = float(u_max)

    def forward(self, obs: Tensor) -> Tensor:
        """``obs (B, D) -> actions (B, 1)`` [m/s^2]."""
        h = obs
        for layer in self.layers[:-1]:
            h = torch.relu(layer(h))
        return self.u_max * torch.tanh(self.layers[-1](h))


class Critic(nn.Module):
    """``Q_k(s, a)``: observation -> first hidden layer; the action joins the second
    (Table 2: ``D -> 400``, ``401 -> 300 -> 100 -> 1``, relu, linear output)."""

    def __init__(self, obs_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        ins = [obs_dim, hidden[0] + 1, *hidden[1:]]
        outs = [*hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(ins, outs, strict=True))

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """``obs (B, D), action (B, 1) -> Q (B, 1)`` (scaled return-to-go)."""
        h = torch.cat([torch.relu(self.layers[0](obs)), action], dim=-1)
        for layer in self.layers[1:-1]:
            h = torch.relu(layer(h))
        return self.layers[-1](h)


@torch.no_grad()
def init_table2(net: Actor | Critic, generator: torch.Generator) -> None:
    """Table 2's initialisation (from DDPG): hidden layers ``U(-1/sqrt(fan_in), +)``, the
    output layer ``U(-3e-3, 3e-3)``, weights and biases. Drawn layer by layer, the weight
    as ``(fan_in, fan_out)`` then the bias: the engine's order, so a seed gives its weights."""
    layers = [layer for layer in net.layers if isinstance(layer, nn.Linear)]
    for i, layer in enumerate(layers):
        bound = 3e-3 if i == len(layers) - 1 else 1.0 / math.sqrt(layer.in_features)
        shape = (layer.in_features, layer.out_features)
        layer.weight.copy_(((torch.rand(shape, generator=generator) * 2 - 1) * bound).T)
        layer.bias.copy_((torch.rand(1, shape[1], generator=generator)[0] * 2 - 1) * bound)


def initial_networks(task: VehicleTask, config: FHDDPGConfig, seed: int) -> Pair:
    """The run's initial actor and critic, drawn once per run (§10: ``spawn_key=(0,)``,
    actor first); every step starts from them."""
    generator = init_generator(seed)
    actor = Actor(task.obs_dim, config.actor_hidden, task.params.u_max)
    critic = Critic(task.obs_dim, config.critic_hidden)
    init_table2(actor, generator)
    init_table2(critic, generator)
    return actor, critic


# --- 2. replay buffer (one per step) ---------------------------------------------------------


class ReplayBuffer:
    """The transitions ``(s, a, y)`` of one step; when full the oldest is overwritten."""

    def __init__(self, capacity: int, obs_dim: int) -> None:
        self.obs = torch.zeros(capacity, obs_dim)
        self.action = torch.zeros(capacity, 1)
        self.target = torch.zeros(capacity, 1)
        self.capacity, self.stored = capacity, 0

    def add(self, obs: Tensor, action: float, target: Tensor) -> None:
        """Store one transition: ``obs (D,)``, the behaviour action, its target ``y``."""
        i = self.stored % self.capacity
        self.obs[i], self.action[i], self.target[i] = obs, action, target
        self.stored += 1

    def sample(self, uniforms: Array) -> tuple[Tensor, Tensor, Tensor]:
        """Rows ``floor(u * filled)`` for ``uniforms (B,)`` in [0, 1): uniform with
        replacement over what is stored, the newest transition included (no warm-up)."""
        idx = torch.as_tensor(np.floor(uniforms * min(self.stored, self.capacity)).astype(int))
        return self.obs[idx], self.action[idx], self.target[idx]


# --- 3. one DDPG-FT update -------------------------------------------------------------------


def ddpg_ft_update(
    actor: Actor,
    critic: Critic,
    actor_opt: torch.optim.Optimizer,
    critic_opt: torch.optim.Optimizer,
    obs: Tensor,
    action: Tensor,
    target: Tensor,
) -> tuple[float, float]:
    """One critic step, then one actor step, on the minibatch ``obs (B, D)``,
    ``action (B, 1)``, ``target (B, 1)``; returns the critic loss and the actor objective.

    The targets ``y = r + Q_k+1(s', mu_k+1(s'))`` were computed with the frozen networks of
    step ``k+1`` when the transitions were made (gamma = 1, no soft update).
    """
    critic_loss = (critic(obs, action) - target).square().mean()
    critic_opt.zero_grad()
    critic_loss.backward()
    critic_opt.step()
    # deterministic policy gradient through the just-updated critic: maximise Q_k(s, mu_k(s))
    objective = critic(obs, actor(obs)).mean()
    actor_opt.zero_grad()
    (-objective).backward(inputs=list(actor.parameters()))  # the critic's weights stay put
    actor_opt.step()
    return critic_loss.item(), objective.item()


# --- 4. DDPG-FT training of one step k --------------------------------------------------------

CHUNK = 4096
"""Episodes whose randomness is drawn at once (the engine's order of draws, §10)."""


def train_step(
    task: VehicleTask,
    k: int,
    seed: int,
    config: FHDDPGConfig,
    initial: Pair,
    successor: Pair | None,
) -> Pair:
    """Train ``(mu_k, Q_k)`` by DDPG-FT (§3): ``E`` episodes of one transition and one update.

    ``initial`` are the run's initial networks (copied, fresh Adam); ``successor`` the
    trained ``(mu_k+1, Q_k+1)``, frozen in the targets, or ``None`` for ``k = K-2``, whose
    targets use the myopic last step exactly: ``Q_K-1(s', a') = r(s', a')``, ``mu_K-1 = 0``.
    """
    p, cfg = task.params, config
    actor, critic = copy.deepcopy(initial)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr_actor)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.lr_critic)
    buffer = ReplayBuffer(min(cfg.buffer_size, cfg.episodes_per_step), task.obs_dim)
    rng = step_rng(seed, k)  # every draw of step k (§10): a resumed run is the same run
    ou = 0.0  # the OU process restarts at x = 0 in every step (§5)
    for first in range(0, cfg.episodes_per_step, CHUNK):
        n = min(CHUNK, cfg.episodes_per_step - first)
        starts = task.sample_start(rng, n, cfg.box)  # swept start states (§4)
        leader, leader_next = task.sample_leader_pair(rng, n)
        eps = rng.standard_normal(n)
        minibatches = rng.random((n, cfg.batch_size))
        for e in range(n):
            state = map_arrays(lambda f: f[e : e + 1], starts)  # noqa: B023
            u, obs = task.observe(state, leader[e : e + 1], k)  # predecessors decide at k
            s = torch.as_tensor(obs, dtype=torch.float32)
            ou = (1.0 - cfg.ou_theta) * ou + cfg.ou_sigma * eps[e]
            with torch.no_grad():
                a = float(np.clip(actor(s).item() + ou, p.u_min, p.u_max))
            nxt, reward, _ = task.advance(state, u, np.array([a]), k)
            u_next, obs_next = task.observe(nxt, leader_next[e : e + 1], k + 1)
            if successor is None:  # k+1 = K-1: y = r + r(s', 0)
                reward = reward + task.advance(nxt, u_next, np.zeros(1), k + 1)[1]
            y = torch.as_tensor(reward, dtype=torch.float32).view(1, 1)
            if successor is not None:
                mu_next, q_next = successor
                s_next = torch.as_tensor(obs_next, dtype=torch.float32)
                with torch.no_grad():
                    y = y + q_next(s_next, mu_next(s_next))
            buffer.add(s[0], a, y[0])
            ddpg_ft_update(actor, critic, actor_opt, critic_opt, *buffer.sample(minibatches[e]))
    return actor, critic


# --- 5. backward induction -------------------------------------------------------------------


def train(task: VehicleTask, seed: int, config: FHDDPGConfig | None = None) -> dict[int, Pair]:
    """FH-DDPG of one run: ``{k: (mu_k, Q_k)}`` for ``k = 0 .. K-2``, trained backward.

    Step ``K-1`` is not trained: its policy is ``u = 0`` and its value the last reward (§2).
    """
    cfg = FHDDPGConfig() if config is None else config
    check_supported(task, cfg)
    initial = initial_networks(task, cfg, seed)
    horizon = task.params.horizon
    trained: dict[int, Pair] = {}
    for k in range(horizon - 2, -1, -1):
        trained[k] = train_step(task, k, seed, cfg, initial, trained.get(k + 1))
    return trained


_IMPLEMENTED = {
    "episodes_per_step",
    "actor_hidden",
    "critic_hidden",
    "lr_actor",
    "lr_critic",
    "batch_size",
    "buffer_size",
    "ou_theta",
    "ou_sigma",
    "box",
    "eval_every",  # evaluations only (Fig 4), not the weights
    "compile",  # speed only
}


def check_supported(task: VehicleTask, config: FHDDPGConfig) -> None:
    """``ValueError`` naming the first field beyond the paper's protocol that is not at its
    default (this file implements that protocol only), or a V2X channel on ``task``."""
    default = FHDDPGConfig()
    for f in dataclasses.fields(FHDDPGConfig):
        if f.name not in _IMPLEMENTED and getattr(config, f.name) != getattr(default, f.name):
            raise ValueError(
                f"{f.name}: the reference implements the paper's protocol only; must be "
                f"{getattr(default, f.name)!r}, got {getattr(config, f.name)!r}"
            )
    if task.channel is not None:
        raise ValueError("task.channel: the reference trains without a V2X channel only")
