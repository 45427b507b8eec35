"""The pieces of a (FH-)DDPG update for a whole ensemble at once (docs/fhddpg.md §7, §9).

:class:`EnsembleUpdate` owns an ensemble's online and target networks and one
Adam per network kind over the stacked parameters. The ensemble loss is the
sum of the members' mean losses, so each member's gradient is that of its own
loss and (Adam being elementwise) every member receives exactly the update it
would get alone. The trainer, the DDPG baseline and the benchmark share it.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic

__all__ = ["EnsembleUpdate", "make_adam"]


def make_adam(params: Sequence[Tensor], lr: float) -> torch.optim.Adam:
    """Adam with the fastest implementation available for the parameters' device."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused Adam unsupported on this device/build
        return torch.optim.Adam(params, lr=lr, foreach=True)


class EnsembleUpdate:
    """Online/target actor and critic of ``R`` members plus their optimizers.

    Parameters
    ----------
    actor, critic : online networks (trained).
    lr_actor, lr_critic : base Adam learning rates.
    bf16 : run the matmuls under bfloat16 autocast (weights, Adam and losses stay float32).

    The target networks ``target_actor``, ``target_critic`` (no gradients) start as
    copies of the online ones; FH-DDPG overwrites them with the trained step ``k+1``,
    DDPG moves them with :meth:`soft_update`.
    """

    def __init__(
        self,
        actor: EnsembleActor,
        critic: EnsembleCritic,
        lr_actor: float,
        lr_critic: float,
        bf16: bool = False,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.target_actor = copy.deepcopy(actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        self.lr_actor, self.lr_critic = lr_actor, lr_critic
        self.bf16 = bf16
        self.actor_params = list(actor.parameters())
        self.critic_params = list(critic.parameters())
        self.reset_optimizers()

    def reset_optimizers(self) -> None:
        """Fresh Adam states (every FH-DDPG step starts its own optimisation)."""
        self.actor_opt = make_adam(self.actor_params, self.lr_actor)
        self.critic_opt = make_adam(self.critic_params, self.lr_critic)

    def set_lr_factor(self, factor: float) -> None:
        """Scale both learning rates by ``factor`` (schedules)."""
        for opt, lr in ((self.actor_opt, self.lr_actor), (self.critic_opt, self.lr_critic)):
            for group in opt.param_groups:
                group["lr"] = lr * factor

    def autocast(self) -> contextlib.AbstractContextManager[Any]:
        """bfloat16 autocast when enabled, else a no-op."""
        if self.bf16:
            device = self.actor_params[0].device.type
            return torch.autocast(device, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def act(self, obs: Tensor) -> Tensor:
        """Online actions ``(R, B, 1)`` without gradients."""
        with torch.inference_mode(), self.autocast():
            return self.actor(obs).float()

    def target_value(self, next_obs: Tensor) -> Tensor:
        """``Q'(s', mu'(s'))`` of the target networks, ``(R, B, 1)``."""
        with torch.inference_mode(), self.autocast():
            return self.target_critic(next_obs, self.target_actor(next_obs)).float()

    def critic_step(self, obs: Tensor, action: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """One critic step on ``(R, B, D), (R, B, 1), (R, B, 1)``; returns loss, mean Q ``(R,)``."""
        with self.autocast():
            q = self.critic(obs, action).float()
        loss = (q - target).square().mean(dim=(1, 2))
        self.critic_opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.critic_opt.step()
        return loss.detach(), q.detach().mean(dim=(1, 2))

    def actor_step(self, obs: Tensor) -> Tensor:
        """One deterministic-policy-gradient step on ``obs (R, B, D)``; returns mean Q ``(R,)``."""
        with self.autocast():
            q = self.critic(obs, self.actor(obs)).float()
        objective = q.mean(dim=(1, 2))
        self.actor_opt.zero_grad(set_to_none=True)
        (-objective.sum()).backward(inputs=self.actor_params)  # no critic weight gradients
        self.actor_opt.step()
        return objective.detach()

    def update(self, obs: Tensor, action: Tensor, target: Tensor) -> Tensor:
        """One critic step, then one actor step on the same ``obs`` (docs/fhddpg.md §7).

        Returns ``(3, R)``: critic loss, actor objective and mean ``Q(s, a)`` per member.
        """
        loss, q_mean = self.critic_step(obs, action, target)
        objective = self.actor_step(obs)
        return torch.stack([loss, objective, q_mean])

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        """Polyak-average the targets: ``target <- (1 - tau) target + tau online``."""
        online = [*self.actor.parameters(), *self.critic.parameters()]
        targets = [*self.target_actor.parameters(), *self.target_critic.parameters()]
        for t, p in zip(targets, online, strict=True):
            t.lerp_(p, tau)
