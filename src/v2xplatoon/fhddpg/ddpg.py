"""Standard DDPG baseline: one stationary actor/critic, soft targets (docs/fhddpg.md §13).

The same networks, noise and replay as FH-DDPG's ``paper`` protocol, but a
single actor ``mu(s)`` for every step (time is not in the state), a discounted
critic with Polyak-averaged target networks (``tau``), and episodes rolled out
from the paper's initial state on the :class:`~v2xplatoon.sim.task.VehicleTask`
instead of swept start states. The end of an episode is a time limit, so by default the critic
bootstraps there (``terminal_at_horizon=False``).

Several members ``(task, seed)`` train at once as an ensemble (one episode
each, stacked networks), each on its own random stream as it would alone, up to
the float rounding of the stacked matmuls (docs/performance.md §11).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from v2xplatoon.fhddpg.buffer import ReplayBuffer
from v2xplatoon.fhddpg.members import Ensemble, Group, Member, ddpg_rng
from v2xplatoon.fhddpg.networks import (
    EnsembleActor,
    EnsembleCritic,
    Layers,
    actor_forward,
    critic_forward,
    draw_initial,
)
from v2xplatoon.fhddpg.noise import OUNoise
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.sim.params import reject_unknown_keys
from v2xplatoon.sim.ssdp import SSDP, get_ssdp
from v2xplatoon.sim.state import SimState
from v2xplatoon.sim.task import VehicleTask

__all__ = ["DDPGConfig", "DDPGPolicy", "train_ddpg"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DDPGConfig:
    """Hyper-parameters of the DDPG baseline (shared ones default to FH-DDPG's Table 2)."""

    episodes: int = 1000
    """Training episodes of K steps from the initial state; one update per step. >= 1."""
    actor_hidden: tuple[int, ...] = (400, 300, 100)
    """Actor hidden widths, relu (Table 2)."""
    critic_hidden: tuple[int, ...] = (400, 300, 100)
    """Critic hidden widths, relu; the action joins at the second hidden layer (Table 2)."""
    lr_actor: float = 1e-5
    """Adam learning rate of the actor. > 0."""
    lr_critic: float = 1e-4
    """Adam learning rate of the critic. > 0."""
    gamma: float = 0.99
    """Discount factor. In (0, 1]."""
    tau: float = 0.001
    """Soft target update rate: target <- (1 - tau) target + tau online. In (0, 1]."""
    batch_size: int = 128
    """Minibatch size. >= 1."""
    buffer_size: int = 20000
    """Replay capacity (oldest dropped). >= 1."""
    learning_starts: int = 128
    """Transitions collected before the first update. >= 1."""
    ou_theta: float = 0.15
    """OU mean reversion. In [0, 1]."""
    ou_sigma: float = 0.5
    """OU scale [m/s^2]. >= 0."""
    terminal_at_horizon: bool = False
    """Treat the episode end as terminal (no bootstrap) instead of a time limit."""
    device: str = "cpu"
    """``"cpu"`` or ``"cuda"``."""

    def __post_init__(self) -> None:
        for name in ("episodes", "batch_size", "buffer_size", "learning_starts"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"DDPGConfig.{name}: must be an integer >= 1, got {v!r}")
        for name in ("actor_hidden", "critic_hidden"):
            w = getattr(self, name)
            if not isinstance(w, tuple) or not w or any(not isinstance(x, int) or x < 1 for x in w):
                raise ValueError(f"DDPGConfig.{name}: needs a non-empty tuple of integers >= 1")
        ranges = (
            ("lr_actor", 0, math.inf, True),
            ("lr_critic", 0, math.inf, True),
            ("gamma", 0, 1, True),
            ("tau", 0, 1, True),
            ("ou_theta", 0, 1, False),
            ("ou_sigma", 0, math.inf, False),
        )
        for name, lo, hi, lo_open in ranges:
            v = getattr(self, name)
            ok = (
                isinstance(v, int | float)
                and math.isfinite(v)
                and v <= hi
                and (v > lo if lo_open else v >= lo)
            )
            if not ok:
                rng = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
                raise ValueError(f"DDPGConfig.{name}: must be in {rng}, got {v!r}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"DDPGConfig.device: must be 'cpu' or 'cuda', got {self.device!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DDPGConfig:
        """Build from a dict; unknown keys rejected."""
        reject_unknown_keys(cls, data, "DDPGConfig")
        conv: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**conv)


class DDPGPolicy:
    """A stationary DDPG actor (Controller protocol; ``k`` is ignored)."""

    def __init__(
        self, ssdp: SSDP | str, actor: Layers, critic: Layers, u_bounds: tuple[float, float]
    ) -> None:
        self.ssdp = get_ssdp(ssdp)
        self.actor, self.critic = actor, critic
        self.u_min, self.u_max = u_bounds
        self._scale = torch.full((1, 1, 1), float(self.u_max))

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` inputs [m/s^2] for ``(B, d)`` observations."""
        x = torch.from_numpy(np.asarray(obs, dtype=np.float64)).float().unsqueeze(0)
        with torch.inference_mode():
            a = actor_forward(self.actor, x, self._scale)
        return np.clip(a[0, :, 0].double().numpy(), self.u_min, self.u_max)

    def critic_value(self, obs: Array, action: Array) -> Array:
        """Discounted ``Q(s, a)`` as ``(B,)``."""
        x = torch.from_numpy(np.asarray(obs, dtype=np.float64)).float().unsqueeze(0)
        a = torch.from_numpy(np.asarray(action, dtype=np.float64)).float().view(1, -1, 1)
        with torch.inference_mode():
            return critic_forward(self.critic, x, a)[0, :, 0].double().numpy()


def train_ddpg(
    members: Sequence[Member | tuple[VehicleTask, int]],
    config: DDPGConfig,
    progress: Callable[[int], None] | None = None,
) -> list[DDPGPolicy]:
    """Train one stationary DDPG agent per member; returns their policies.

    Every member plays ``config.episodes`` episodes of ``K`` steps from the paper's
    initial state with its own leader inputs; all randomness comes from
    :func:`~v2xplatoon.fhddpg.members.ddpg_rng` (weights: the same initial draw as
    FH-DDPG). ``progress(episode)`` is called after each episode.
    """
    ens, cfg, dev = Ensemble.of(members), config, torch.device(config.device)
    r, horizon, lo, hi = len(ens), ens.horizon, ens.bounds[:, 0], ens.bounds[:, 1]
    actor = EnsembleActor(ens.obs_dims, cfg.actor_hidden, hi.tolist(), device=dev)
    critic = EnsembleCritic(ens.obs_dims, cfg.critic_hidden, device=dev)
    draw_initial(actor, critic, ens.init_generators())
    engine = EnsembleUpdate(actor, critic, cfg.lr_actor, cfg.lr_critic)
    rngs = [ddpg_rng(int(m.seed)) for m in ens.members]
    # a transition is one row of these columns, written in one copy (ReplayBuffer.add_row)
    widths = {"obs": ens.width, "next": ens.width, "action": 1, "reward": 1, "cont": 1}
    buffer = ReplayBuffer(r, cfg.buffer_size, widths, dev)
    ou = OUNoise(cfg.ou_theta, cfg.ou_sigma, (r,))
    groups = _sim_groups(ens)
    group_rows = [np.asarray(g.members) for g in groups]
    cont = np.ones((horizon, r, 1))
    if cfg.terminal_at_horizon:
        cont[-1] = 0.0
    for episode in range(cfg.episodes):
        lead = np.stack(
            [
                m.task.leader.sample(g, 1, horizon + 1)[0]
                for m, g in zip(ens.members, rngs, strict=True)
            ]
        )  # (R, K+1)
        eps = np.stack([g.standard_normal(horizon) for g in rngs])  # (R, K)
        draws = np.stack([g.random((horizon, cfg.batch_size)) for g in rngs])  # (R, K, B)
        ou.reset()
        noise = ou.path(eps.T)  # (K, R)
        stored = buffer.stored + 1 + np.arange(horizon, dtype=np.int64)  # held at each update
        minibatch_rows = buffer.flat_rows(draws, stored)  # (K, R, B)
        states = [g.task.initial_state(len(g.members), rngs[g.members[0]]) for g in groups]
        inputs, obs = _observe(ens, groups, states, lead[:, 0], 0)
        for k in range(horizon):
            x = torch.as_tensor(obs, dtype=torch.float32, device=dev).unsqueeze(1)
            mu = engine.act(x)[:, 0, 0].cpu().double().numpy()
            action = np.clip(mu + noise[k], lo, hi)
            reward = np.empty(r)
            for j, (g, rows) in enumerate(zip(groups, group_rows, strict=True)):
                states[j], reward[rows], _ = g.task.advance(states[j], inputs[j], action[rows], k)
            inputs, obs_next = _observe(
                ens, groups, states, lead[:, k + 1], min(k + 1, horizon - 1)
            )
            buffer.add_row(
                np.concatenate([obs, obs_next, action[:, None], reward[:, None], cont[k]], axis=1)
            )
            obs = obs_next
            if stored[k] < cfg.learning_starts:
                continue
            b = buffer.gather(minibatch_rows[k])
            target = b["reward"] + cfg.gamma * b["cont"] * engine.target_value(b["next"])
            engine.update(b["obs"], b["action"], target)
            engine.soft_update(cfg.tau)
        if progress is not None:
            progress(episode + 1)
    return [
        DDPGPolicy(
            m.task.ssdp,
            _unsqueeze(actor.member_layers(i)),
            _unsqueeze(critic.member_layers(i)),
            (m.task.params.u_min, m.task.params.u_max),
        )
        for i, m in enumerate(ens.members)
    ]


def _unsqueeze(layers: Layers) -> Layers:
    return [(w.unsqueeze(0), b.unsqueeze(0)) for w, b in layers]


def _sim_groups(ens: Ensemble) -> list[Group]:
    """The ensemble's groups of members that simulate alike, each stepped as one batch;
    the simulator is elementwise over its batch, so each member's episode is the one it
    would have alone, bit for bit. Under a channel the episode keys come from each
    member's own stream (``initial_state``), so those members step one by one."""
    out: list[Group] = []
    for g in ens.groups:
        if g.task.channel is None:
            out.append(g)
        else:
            out.extend(Group(g.task, (i,)) for i in g.members)
    return out


def _observe(
    ens: Ensemble, groups: Sequence[Group], states: list[SimState], leader_u: Array, k: int
) -> tuple[list[Array], Array]:
    """Predecessors decide at ``k``: each group's inputs ``u (G, N)``, padded ``obs (R, D)``."""
    inputs, obs = [], np.zeros((len(ens), ens.width))
    for g, state in zip(groups, states, strict=True):
        rows = list(g.members)
        u, o = g.task.observe(state, leader_u[rows], k)
        inputs.append(u)
        obs[rows, : o.shape[1]] = o
    return inputs, obs
