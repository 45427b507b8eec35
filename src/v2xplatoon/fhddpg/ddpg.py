"""Standard DDPG baseline: one stationary actor/critic, soft targets (issue 3 item 3).

What the finite-horizon framework buys is measured against this: the same
networks, noise and replay as FH-DDPG, but a single actor ``mu(s)`` for every
step (time is not in the state), a discounted critic with Polyak-averaged
target networks (``tau``), and episodes rolled out from the paper's initial
state on the :class:`~v2xplatoon.sim.task.VehicleTask` instead of swept start
states. The end of an episode is a time limit, so by default the critic
bootstraps there (``terminal_at_horizon=False``).

Several members ``(task, seed)`` train at once as an ensemble (one episode
each, stacked networks), each exactly as it would alone.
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

from v2xplatoon.fhddpg.batch_env import group_members
from v2xplatoon.fhddpg.networks import (
    EnsembleActor,
    EnsembleCritic,
    Layers,
    actor_forward,
    critic_forward,
    draw_mlp,
)
from v2xplatoon.fhddpg.trainer import Member
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.sim.params import reject_unknown_keys
from v2xplatoon.sim.ssdp import SSDP, get_ssdp
from v2xplatoon.sim.task import VehicleTask

__all__ = ["DDPGConfig", "DDPGPolicy", "train_ddpg"]

Array = NDArray[np.float64]
_TAG_INIT, _TAG_RUN = 0, 2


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
    ``SeedSequence(seed, spawn_key=(2,))`` (weights: the same initial draw as FH-DDPG).
    ``progress(episode)`` is called after each episode.
    """
    mem = [m if isinstance(m, Member) else Member(*m) for m in members]
    if not mem:
        raise ValueError("members: needs at least one (task, seed) pair")
    cfg, dev = config, torch.device(config.device)
    r, horizon = len(mem), mem[0].task.params.horizon
    if any(m.task.params.horizon != horizon for m in mem):
        raise ValueError("members: all tasks must share the horizon K")
    dims = [m.task.obs_dim for m in mem]
    width = max(dims)
    bounds = np.array([[m.task.params.u_min, m.task.params.u_max] for m in mem])
    groups = group_members([m.task for m in mem])

    def nets() -> tuple[EnsembleActor, EnsembleCritic]:
        return (
            EnsembleActor(dims, cfg.actor_hidden, bounds[:, 1].tolist(), device=dev),
            EnsembleCritic(dims, cfg.critic_hidden, device=dev),
        )

    actor, critic = nets()
    for i, m in enumerate(mem):
        seed_state = np.random.SeedSequence(int(m.seed), spawn_key=(_TAG_INIT,))
        gen = torch.Generator().manual_seed(
            int(seed_state.generate_state(1, np.uint64)[0]) & (2**63 - 1)
        )
        actor.load_member(i, draw_mlp(gen, actor.true_fan_ins(i), actor.widths()))
        critic.load_member(i, draw_mlp(gen, critic.true_fan_ins(i), critic.widths()))
    target_actor, target_critic = nets()
    target_actor.load_state_dict(actor.state_dict())
    target_critic.load_state_dict(critic.state_dict())
    engine = EnsembleUpdate(actor, critic, target_actor, target_critic, cfg.lr_actor, cfg.lr_critic)
    online = [*actor.parameters(), *critic.parameters()]
    targets = [*target_actor.parameters(), *target_critic.parameters()]
    rngs = [
        np.random.default_rng(np.random.SeedSequence(int(m.seed), spawn_key=(_TAG_RUN,)))
        for m in mem
    ]
    cap = cfg.buffer_size
    buf = {
        name: torch.zeros(r, cap, w, device=dev)
        for name, w in (("obs", width), ("next", width), ("action", 1), ("reward", 1), ("cont", 1))
    }
    rows = torch.arange(r, device=dev).view(-1, 1)
    stored = 0
    for episode in range(cfg.episodes):
        lead = np.stack(
            [m.task.leader.sample(g, 1, horizon + 1)[0] for m, g in zip(mem, rngs, strict=True)]
        )  # (R, K+1)
        eps = np.stack([g.standard_normal(horizon) for g in rngs])  # (R, K)
        draws = np.stack([g.random((horizon, cfg.batch_size)) for g in rngs])  # (R, K, B)
        state = [m.task.initial_state(1) for m in mem]
        obs = _observe(groups, state, lead[:, 0], 0, width, r)
        ou = np.zeros(r)
        for k in range(horizon):
            ou = (1.0 - cfg.ou_theta) * ou + cfg.ou_sigma * eps[:, k]
            x = torch.as_tensor(obs, dtype=torch.float32, device=dev).unsqueeze(1)
            with torch.inference_mode():
                mu = actor(x)[:, 0, 0].cpu().double().numpy()
            action = np.clip(mu + ou, bounds[:, 0], bounds[:, 1])
            reward = np.empty(r)
            for g in groups:
                for i in g.members:
                    u, _ = g.task.observe(state[i], lead[i, k : k + 1], k)
                    state[i], rew, _ = g.task.advance(state[i], u, action[i : i + 1], k)
                    reward[i] = rew[0]
            k_next = min(k + 1, horizon - 1)
            obs_next = _observe(groups, state, lead[:, k + 1], k_next, width, r)
            pos = stored % cap
            done = cfg.terminal_at_horizon and k == horizon - 1
            cont = np.full((r, 1), 0.0 if done else 1.0)
            for name, val in (
                ("obs", obs),
                ("next", obs_next),
                ("action", action[:, None]),
                ("reward", reward[:, None]),
                ("cont", cont),
            ):
                buf[name][:, pos] = torch.as_tensor(val, dtype=torch.float32, device=dev)
            stored += 1
            obs = obs_next
            if stored < cfg.learning_starts:
                continue
            filled = min(stored, cap)
            idx = torch.as_tensor(np.floor(draws[:, k] * filled).astype(np.int64), device=dev)
            s, s2, a, rew_t, cont_t = (
                buf[n][rows, idx] for n in ("obs", "next", "action", "reward", "cont")
            )
            engine.critic_step(s, a, rew_t + cfg.gamma * cont_t * engine.target_value(s2))
            engine.actor_step(s)
            with torch.no_grad():
                for t, p in zip(targets, online, strict=True):
                    t.lerp_(p, cfg.tau)
        if progress is not None:
            progress(episode + 1)
    out = []
    for i, m in enumerate(mem):
        out.append(
            DDPGPolicy(
                m.task.ssdp,
                _unsqueeze(actor.member_layers(i)),
                _unsqueeze(critic.member_layers(i)),
                (m.task.params.u_min, m.task.params.u_max),
            )
        )
    return out


def _unsqueeze(layers: Layers) -> Layers:
    return [(w.unsqueeze(0), b.unsqueeze(0)) for w, b in layers]


def _observe(
    groups: Sequence[Any], state: list[Any], lead: Array, k: int, width: int, r: int
) -> Array:
    obs = np.zeros((r, width))
    for g in groups:
        for i in g.members:
            _, o = g.task.observe(state[i], lead[i : i + 1], k)
            obs[i, : o.shape[1]] = o[0]
    return obs
