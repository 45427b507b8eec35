"""The pieces of a (FH-)DDPG update for a whole ensemble at once (docs/fhddpg.md §7, §9).

:class:`EnsembleUpdate` owns an ensemble's online and target networks and one
Adam per network kind over the stacked parameters. The ensemble loss is the
sum of the members' mean losses, so each member's gradient is that of its own
loss and (Adam being elementwise) every member receives exactly the update it
would get alone. The trainer, the DDPG baseline and the benchmark share it.

Two implementations of the same update: for the Table 2 critic the gradients are
written out (:mod:`.grads`, optionally :func:`torch.compile`-d; in bf16 on working
copies of the weights) and Adam is PyTorch's functional kernel; the quadratic
critic goes through autograd and ``torch.optim.Adam`` (bf16: autocast), and
``autograd=True`` forces that path (the tests compare the two).
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from v2xplatoon.fhddpg.grads import (
    actor_grads,
    adam_step,
    critic_grads,
    pair_loss,
    paired_critic_grads,
)
from v2xplatoon.fhddpg.networks import QUADRATIC_OUTPUTS, EnsembleActor, EnsembleCritic

__all__ = ["EnsembleUpdate", "make_adam", "cpu_bf16_fast", "block_rows"]


def cpu_bf16_fast() -> bool:
    """Whether this CPU runs oneDNN's bfloat16 kernels natively (AVX-512 and newer: AVX512-BF16,
    AMX); without them bf16 matmuls go through slow conversions (README "Performance": bf16
    updates at 0.06-0.14x the float32 rate on an AVX2 CPU), so ``dtype = "bfloat16"`` does
    not pay there and :class:`EnsembleUpdate` warns."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without oneDNN
        return False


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
    bf16 : compute in bfloat16: the hand-written update keeps bf16 working copies of the
        weights (refreshed once after each Adam step) and runs every matmul and
        elementwise step on them; weights, Adam and losses stay float32. Through
        autograd (``autograd=True``, the quadratic critic) and for the target networks
        it is bf16 autocast instead.
    autograd : use autograd and ``torch.optim.Adam`` even where the hand-written
        gradients apply (the reference implementation).
    compile : wrap the hand-written gradients in :func:`torch.compile` (fuses their
        elementwise work; each new shape compiles once, tens of seconds).
    pair_weight : weight of :func:`.grads.pair_loss` in the critic's loss (0: none), for
        minibatches of paired actions (``FHDDPGConfig.paired_actions``).
    actor_half : the minibatch's rows ``B/2 ..`` repeat the states of rows ``.. B/2``
        (paired actions): the actor step, which sees states only, runs on the first
        half (``FHDDPGConfig.actor_distinct_states``).
    critic_half : with the same minibatches, the hand-written critic step computes its
        state-only layers once per pair (:func:`.grads.paired_critic_grads`,
        ``FHDDPGConfig.critic_distinct_states``); autograd (and a critic of one hidden
        layer) computes them on every row, the same maths.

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
        autograd: bool = False,
        compile: bool = False,
        pair_weight: float = 0.0,
        actor_half: bool = False,
        critic_half: bool = False,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.pair_weight = pair_weight
        self.actor_half = actor_half
        self.critic_half = critic_half
        self.target_actor = copy.deepcopy(actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        self.lr_actor, self.lr_critic = lr_actor, lr_critic
        self.bf16 = bf16
        self.actor_params = list(actor.parameters())
        self.critic_params = list(critic.parameters())
        self._polyak: tuple[list[Tensor], list[Tensor]] = (  # the parameters: writes are in place
            [*self.target_actor.parameters(), *self.target_critic.parameters()],
            [*self.actor_params, *self.critic_params],
        )
        device = self.actor_params[0].device.type
        if bf16 and device == "cpu" and not cpu_bf16_fast():
            warnings.warn(
                f"dtype bfloat16: this CPU ({torch.backends.cpu.get_cpu_capability()}) has no "
                "native bf16 kernels, so bf16 updates run several times slower than float32 "
                'here; use dtype = "float32"',
                RuntimeWarning,
                stacklevel=2,
            )
        quadratic = critic.outputs == QUADRATIC_OUTPUTS
        self.hand_written = not (autograd or quadratic)
        """Whether :meth:`update` uses :mod:`.grads` (else autograd)."""
        self._fused = device in ("cpu", "cuda")
        paired = critic_half and self.hand_written and len(critic.layers) >= 3
        self._critic_grads = paired_critic_grads if paired else critic_grads
        self._actor_grads = actor_grads
        if compile and self.hand_written:
            self._critic_grads = torch.compile(self._critic_grads, dynamic=False)
            self._actor_grads = torch.compile(actor_grads, dynamic=False)
        self._factor = 1.0
        self._members: Tensor | None = None
        self.reset_optimizers()

    def reset_optimizers(self) -> None:
        """Fresh Adam states (every FH-DDPG step starts its own optimisation).

        Call it after writing the online weights from outside (it also refreshes the
        bf16 working copies).
        """
        if self.hand_written:
            self._adam = {
                "actor": _adam_state(self.actor_params, self._fused),
                "critic": _adam_state(self.critic_params, self._fused),
            }
            self._low: dict[str, _Operands] | None = None
            if self.bf16:
                self._low = {
                    "actor": _low_copies(self.actor),
                    "critic": _low_copies(self.critic),
                }
            return
        self.actor_opt = make_adam(self.actor_params, self.lr_actor)
        self.critic_opt = make_adam(self.critic_params, self.lr_critic)

    def set_lr_factor(self, factor: float, members: Tensor | None = None) -> None:
        """Scale both learning rates by ``factor`` (schedules), and each member's further by
        ``members (R,)`` in [0, 1] if given (``None``: 1 for all).

        Adam's step is linear in the learning rate (no weight decay), so a member's factor
        scales its parameter change: each step moves a member ``members[m]`` of the way
        from its weights before to the step's at the common rate; its moments advance as
        at any rate.
        """
        self._factor = factor
        self._members = members
        if self.hand_written:
            return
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
            return _in_blocks(lambda x: self.actor(x).float(), obs)

    def target_value(self, next_obs: Tensor) -> Tensor:
        """``Q'(s', mu'(s'))`` of the target networks, ``(R, B, 1)``."""
        with torch.inference_mode(), self.autocast():
            return _in_blocks(
                lambda x: self.target_critic(x, self.target_actor(x)).float(), next_obs
            )

    def critic_step(self, obs: Tensor, action: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """One critic step on ``(R, B, D), (R, B, 1), (R, B, 1)``; returns loss, mean Q ``(R,)``."""
        with self.autocast():
            q = self.critic(obs, action).float()
        err = q - target
        loss = err.square().mean(dim=(1, 2))
        total = loss + self.pair_weight * pair_loss(err) if self.pair_weight > 0.0 else loss
        self.critic_opt.zero_grad(set_to_none=True)
        total.sum().backward()
        with self._member_rates(self.critic_params):
            self.critic_opt.step()
        return loss.detach(), q.detach().mean(dim=(1, 2))

    def actor_step(self, obs: Tensor) -> Tensor:
        """One deterministic-policy-gradient step on ``obs (R, B, D)``; returns mean Q ``(R,)``."""
        with self.autocast():
            q = self.critic(obs, self.actor(obs)).float()
        objective = q.mean(dim=(1, 2))
        self.actor_opt.zero_grad(set_to_none=True)
        (-objective.sum()).backward(inputs=self.actor_params)  # no critic weight gradients
        with self._member_rates(self.actor_params):
            self.actor_opt.step()
        return objective.detach()

    def update(self, obs: Tensor, action: Tensor, target: Tensor) -> Tensor:
        """One critic step, then one actor step on the same ``obs`` (docs/fhddpg.md §7).

        Returns ``(3, R)``: critic loss, actor objective and mean ``Q(s, a)`` per member.
        """
        if not self.hand_written:
            loss, q_mean = self.critic_step(obs, action, target)
            objective = self.actor_step(self._actor_rows(obs))
            return torch.stack([loss, objective, q_mean])
        low = self._low
        a = _Operands.of(self.actor) if low is None else low["actor"]
        c = _Operands.of(self.critic) if low is None else low["critic"]
        if low is not None:
            obs, action = obs.to(torch.bfloat16), action.to(torch.bfloat16)
        with torch.no_grad():
            grads, loss, q_mean = self._critic_grads(
                c.layers,
                c.in_scale,
                c.action_scale,
                obs,
                action,
                target,
                self.critic.activation,
                self.pair_weight,
            )
            self._apply("critic", grads, c)
            assert a.action_scale is not None
            grads, objective = self._actor_grads(
                a.layers,
                c.layers,
                a.in_scale,
                a.action_scale,
                c.in_scale,
                c.action_scale,
                self._actor_rows(obs),
                self.critic.activation,
            )
            self._apply("actor", grads, a)
        return torch.stack([loss, objective, q_mean])

    def _actor_rows(self, obs: Tensor) -> Tensor:
        """The actor step's states: ``obs (R, B, D)``, or its first ``B/2`` rows with
        ``actor_half``."""
        return obs[:, : obs.shape[1] // 2] if self.actor_half else obs

    def _apply(self, kind: str, grads: Sequence[Tensor], operands: _Operands) -> None:
        """Adam on network ``kind`` ("actor"/"critic") with float32 ``grads``, then refresh
        its bf16 working copies ``operands`` (when computing in bf16)."""
        params = self.actor_params if kind == "actor" else self.critic_params
        lr = self.lr_actor if kind == "actor" else self.lr_critic
        with self._member_rates(params):
            adam_step(
                params, [g.float() for g in grads], self._adam[kind], lr * self._factor, self._fused
            )
        if self._low is not None:
            operands.refresh(params)

    @contextlib.contextmanager
    def _member_rates(self, params: Sequence[Tensor]) -> Iterator[None]:
        """Around an optimizer step on ``params`` (each ``(R, ...)``): scale each member's
        change by its factor (:meth:`set_lr_factor`); nothing without factors."""
        if self._members is None:
            yield
            return
        before = [p.detach().clone() for p in params]
        yield
        with torch.no_grad():
            for p, b in zip(params, before, strict=True):
                keep = (1.0 - self._members).to(p.dtype).view(-1, *([1] * (p.dim() - 1)))
                p.lerp_(b, keep)

    def select(self, rows: Sequence[int]) -> EnsembleUpdate:
        """An engine of members ``rows`` (ascending) alone, continuing where this one is:
        their online and target weights, Adam moments and step counts, and the learning-rate
        factor are copied, so each of them takes the same next update (up to float rounding
        of the smaller batched kernels). Its gradients are never compiled, whatever this
        engine's: a compiled kernel per ensemble size would recompile at every stop
        (docs/fhddpg.md §16)."""
        actor, critic = self.actor.select(rows), self.critic.select(rows)
        assert isinstance(actor, EnsembleActor) and isinstance(critic, EnsembleCritic)
        with warnings.catch_warnings():  # the bf16 speed warning was given once already
            warnings.simplefilter("ignore", RuntimeWarning)
            sub = EnsembleUpdate(
                actor,
                critic,
                self.lr_actor,
                self.lr_critic,
                bf16=self.bf16,
                autograd=not self.hand_written,
                pair_weight=self.pair_weight,
                actor_half=self.actor_half,
                critic_half=self.critic_half,
            )
        sub.target_actor = self.target_actor.select(rows).requires_grad_(False)  # type: ignore[assignment]
        sub.target_critic = self.target_critic.select(rows).requires_grad_(False)  # type: ignore[assignment]
        sub._polyak = (
            [*sub.target_actor.parameters(), *sub.target_critic.parameters()],
            [*sub.actor_params, *sub.critic_params],
        )
        idx = torch.as_tensor(list(rows), dtype=torch.long, device=self.actor_params[0].device)
        if self.hand_written:
            for kind in ("actor", "critic"):
                mine, theirs = self._adam[kind], sub._adam[kind]
                for key in ("exp_avg", "exp_avg_sq"):
                    theirs[key] = [t.index_select(0, idx) for t in mine[key]]
                theirs["step"] = [t.clone() for t in mine["step"]]
                if self._fused:  # one counter shared by every parameter
                    theirs["step"] = [theirs["step"][0]] * len(theirs["step"])
        else:
            pairs = (
                (self.actor_opt, sub.actor_opt, self.actor_params, sub.actor_params),
                (self.critic_opt, sub.critic_opt, self.critic_params, sub.critic_params),
            )
            for opt, sub_opt, params, sub_params in pairs:
                for p, q in zip(params, sub_params, strict=True):
                    state = opt.state.get(p)
                    if state:
                        sub_opt.state[q] = {
                            "step": state["step"].clone(),
                            "exp_avg": state["exp_avg"].index_select(0, idx),
                            "exp_avg_sq": state["exp_avg_sq"].index_select(0, idx),
                        }
        sub.set_lr_factor(self._factor)
        return sub

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        """Polyak-average the targets: ``target <- (1 - tau) target + tau online``."""
        targets, online = self._polyak
        torch._foreach_lerp_(targets, online, tau)


def _adam_state(params: Sequence[Tensor], fused: bool) -> dict[str, list[Tensor]]:
    """Zero Adam moments and step counters for :func:`.grads.adam_step` (``fused``: one
    counter shared by every parameter)."""
    steps = [torch.zeros((), dtype=torch.float32, device=p.device) for p in params]
    return {
        "exp_avg": [torch.zeros_like(p) for p in params],
        "exp_avg_sq": [torch.zeros_like(p) for p in params],
        "step": [steps[0]] * len(steps) if fused else steps,
    }


_BLOCK_ELEMENTS = 4608
"""Member-rows evaluated at once by :meth:`EnsembleUpdate.act`/``target_value``: a chunk's
thousands of rows per member in blocks of about ``_BLOCK_ELEMENTS / R`` rows keep the
activations in cache. Measured on one thread, 4096 rows, 64-64 actor and 128-128 critic
(``benchmarks/bench_preset_nets.py``): R = 5 fastest at 512 rows, R = 15 at 256,
R = 35 at 128 (1.4-1.8x faster than at 512 in two runs). Rows are independent, so
the block changes the values by float rounding at most (none on this machine for blocks
of 64 rows or more: the benchmark checks the values against 512-row blocks)."""


def block_rows(members: int) -> int:
    """Rows per member and block for an ensemble of ``members``: the largest power of two
    ``<= _BLOCK_ELEMENTS / members``, within [64, 512]."""
    rows = max(1, _BLOCK_ELEMENTS // max(1, members))
    return min(512, max(64, 1 << (rows.bit_length() - 1)))


def _in_blocks(fn: Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """``fn(x)`` for ``x (R, B, D)``, evaluated :func:`block_rows` rows at a time."""
    rows = block_rows(x.shape[0])
    if x.shape[1] <= rows:
        return fn(x)
    return torch.cat([fn(x[:, i : i + rows]) for i in range(0, x.shape[1], rows)], 1)


@dataclass(frozen=True)
class _Operands:
    """What the hand-written gradients of one network need: its layers and input factors
    (for an actor ``action_scale`` is ``u_max``, for a critic the action's factor)."""

    layers: list[tuple[Tensor, Tensor]]
    in_scale: Tensor | None
    action_scale: Tensor | None

    @staticmethod
    def of(net: EnsembleActor | EnsembleCritic) -> _Operands:
        """The network's own float32 parameters and factors."""
        if isinstance(net, EnsembleActor):
            u_max: Tensor = net.action_scale  # type: ignore[assignment]
            return _Operands(net.stacked(), net.input_scale, u_max)
        return _Operands(net.stacked(), net.input_scale, net.action_input_scale)

    def refresh(self, params: Sequence[Tensor]) -> None:
        """Copy (and round) the float32 ``params`` into these working copies."""
        flat = [t for pair in self.layers for t in pair]
        for low, p in zip(flat, params, strict=True):
            low.copy_(p)


def _low_copies(net: EnsembleActor | EnsembleCritic) -> _Operands:
    """bfloat16 working copies of a network's parameters and input factors."""
    ops = _Operands.of(net)

    def low(t: Tensor | None) -> Tensor | None:
        return None if t is None else t.detach().to(torch.bfloat16)

    layers = [(w.detach().to(torch.bfloat16), b.detach().to(torch.bfloat16)) for w, b in ops.layers]
    return _Operands(layers, low(ops.in_scale), low(ops.action_scale))
