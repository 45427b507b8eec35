"""Hand-written gradients of the (FH-)DDPG losses for stacked ensembles (docs/fhddpg.md §9).

For the Table 2 networks (relu MLPs, or critics with another activation of
:data:`.networks.ACTIVATIONS`; the critic's action joins its second layer; the actor's
output is ``tanh(.) * u_max``) the critic's and the actor's gradients are a
handful of batched matmuls. Writing them out, instead of recording an autograd graph
on every update, removes the graph's bookkeeping and the gradients the actor step
does not need (the critic's weights, the first critic layer entirely), which is most
of an update's cost for small networks (``benchmarks/bench_fhddpg.py``).

Everything here is a pure function of tensors (no modules, no state), so it can be
wrapped by :func:`torch.compile` unchanged (``FHDDPGConfig.compile``). The result
equals autograd's up to float rounding (``tests/test_grads.py``).

Shapes: ``R`` members, ``B`` batch rows, ``D`` padded observation width; layers are
``[(W (R, in, out), b (R, 1, out)), ...]`` as in :mod:`.networks`. The functions
compute in the layers' dtype: given bfloat16 copies of the weights, inputs and scales
every matmul and elementwise step runs in bf16 (matrix units accumulate in float32),
while the critic's loss and the returned statistics are float32.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.optim.adam import adam

from v2xplatoon.fhddpg.networks import activate, activation_grad, mlp_forward

__all__ = [
    "backward",
    "critic_grads",
    "paired_critic_grads",
    "pair_loss",
    "actor_grads",
    "adam_step",
]

Layers = Sequence[tuple[Tensor, Tensor]]


def backward(
    layers: Layers,
    inputs: Sequence[Tensor],
    d_out: Tensor,
    weights: bool = True,
    down_to: int = 0,
    activation: str = "relu",
) -> tuple[list[Tensor], Tensor | None]:
    """Back-propagate ``d_out (R, B, out)`` from the output to layer ``down_to``
    through hidden layers of ``activation``.

    Returns the weight gradients ``[gW_0, gb_0, gW_1, ...]`` of layers ``down_to..`` (empty
    with ``weights=False``) and, for ``down_to >= 1``, the gradient with respect to
    ``inputs[down_to]`` (``None`` for ``down_to = 0``: the observations need none).
    ``inputs`` are :func:`.networks.mlp_forward`'s.
    """
    grads: list[Tensor] = []
    d = d_out
    for i in range(len(layers) - 1, down_to - 1, -1):
        w, _ = layers[i]
        h = inputs[i]
        if weights:
            grads[:0] = [torch.bmm(h.transpose(1, 2), d), d.sum(dim=1, keepdim=True)]
        if i == 0:
            return grads, None
        width = layers[i - 1][0].shape[-1] if i > down_to else h.shape[-1]
        if width != h.shape[-1]:  # `extra` joined layer 1: only the previous layer's columns
            w, h = w[:, :width], h[..., :width]
        d = d * w.transpose(-1, -2) if w.shape[-1] == 1 else torch.bmm(d, w.transpose(1, 2))
        if i == down_to:
            return grads, d
        d = activation_grad(d, h, activation)
    return grads, d


def critic_grads(
    critic: Layers,
    in_scale: Tensor | None,
    action_scale: Tensor | None,
    obs: Tensor,
    action: Tensor,
    target: Tensor,
    activation: str = "relu",
    pair_weight: float = 0.0,
) -> tuple[list[Tensor], Tensor, Tensor]:
    """Gradients of ``sum_r mean_B (Q_r(s, a) - y)^2`` with respect to the critic, plus
    ``pair_weight`` times :func:`pair_loss` where it is positive.

    ``obs (R, B, D)``, ``action (R, B, 1)`` [m/s^2], ``target (R, B, 1)``; ``in_scale
    (R, 1, D)`` and ``action_scale (R, 1, 1)`` are the critic's input factors,
    ``activation`` its hidden layers'.
    Returns the gradients (layer order, weight then bias), the plain loss ``(R,)`` and the
    mean Q ``(R,)``.
    """
    x = obs if in_scale is None else obs * in_scale
    a = action if action_scale is None else action * action_scale
    q, inputs = mlp_forward(critic, x, a, activation)
    err, d_q = _loss_grad(q, target, pair_weight)
    grads, _ = backward(critic, inputs, d_q.to(q.dtype), activation=activation)
    return grads, err.square().mean(dim=(1, 2)), q.float().mean(dim=(1, 2))


def _loss_grad(q: Tensor, target: Tensor, pair_weight: float) -> tuple[Tensor, Tensor]:
    """The errors ``err = Q - y`` (float32 whatever the layers' dtype) and the gradient of
    ``sum_r mean_B err^2 + pair_weight * pair_loss(err)`` with respect to ``Q``, ``(R, B, 1)``."""
    err = q.float() - target
    d_q = err * (2.0 / q.shape[1])
    if pair_weight > 0.0:  # d/d err_j of w mean_j (err_j - err_j')^2, and minus it for j'
        half = q.shape[1] // 2
        g = (err[:, :half] - err[:, half:]) * (2.0 * pair_weight / half)
        d_q = d_q + torch.cat([g, -g], dim=1)
    return err, d_q


def paired_critic_grads(
    critic: Layers,
    in_scale: Tensor | None,
    action_scale: Tensor | None,
    obs: Tensor,
    action: Tensor,
    target: Tensor,
    activation: str = "relu",
    pair_weight: float = 0.0,
) -> tuple[list[Tensor], Tensor, Tensor]:
    """:func:`critic_grads` of a paired minibatch, whose rows ``j + B/2`` repeat the states
    of rows ``j`` (``FHDDPGConfig.paired_actions``), with the state-only work done once per
    pair (``FHDDPGConfig.critic_distinct_states``).

    Layer 0 sees the state alone, and layer 1 sees ``[h_0(s), a]``, so ``h_0 W_1`` (all of
    layer 1 but the action's row) is shared by a pair: forward, both on ``B/2`` rows; and
    backward, since the pair's rows meet ``h_0`` with the sum of their layer-1 gradients,
    so layer 1's weight gradient (but the action's row), the gradient into ``h_0`` and
    layer 0's gradients are ``B/2``-row matmuls too. Layers 2.. see every row. The same
    values and gradients as :func:`critic_grads` up to float rounding (sums in another
    order). Needs at least two hidden layers (``critic`` of 3+ layers).
    """
    half = obs.shape[1] // 2
    states = obs[:, :half]
    x = states if in_scale is None else states * in_scale
    a = action if action_scale is None else action * action_scale
    (w0, b0), (w1, b1) = critic[0], critic[1]
    h0 = activate(torch.baddbmm(b0, x, w0), activation)  # (R, B/2, h_0)
    w1_h, w1_a = w1[:, :-1], w1[:, -1:]
    shared = torch.baddbmm(b1, h0, w1_h)  # (R, B/2, h_1)
    h1 = activate(torch.cat([shared, shared], dim=1) + a * w1_a, activation)
    q, rest = mlp_forward(critic[2:], h1, None, activation)
    err, d_q = _loss_grad(q, target, pair_weight)
    # layers 2..: every row; d_h1 is the gradient into layer 1's activated output
    top, d_h1 = backward(critic, [x, h0, *rest], d_q.to(q.dtype), True, 2, activation)
    assert d_h1 is not None
    d_z1 = activation_grad(d_h1, h1, activation)  # (R, B, h_1)
    d_pair = d_z1[:, :half] + d_z1[:, half:]
    g_w1 = torch.cat([torch.bmm(h0.transpose(1, 2), d_pair), torch.bmm(a.transpose(1, 2), d_z1)], 1)
    d_z0 = activation_grad(torch.bmm(d_pair, w1_h.transpose(1, 2)), h0, activation)
    grads = [
        torch.bmm(x.transpose(1, 2), d_z0),
        d_z0.sum(dim=1, keepdim=True),
        g_w1,
        d_z1.sum(dim=1, keepdim=True),
        *top,
    ]
    return grads, err.square().mean(dim=(1, 2)), q.float().mean(dim=(1, 2))


def pair_loss(err: Tensor) -> Tensor:
    """``(R,)`` the mean over pairs ``(j, j + B/2)`` of ``(err_j - err_j')^2`` for critic
    errors ``err = Q - y (R, B, 1)``: the error in the pairs' differences ``Q_j - Q_j'``
    against ``y_j - y_j'`` (``FHDDPGConfig.paired_actions``)."""
    half = err.shape[1] // 2
    return (err[:, :half] - err[:, half:]).square().mean(dim=(1, 2))


def actor_grads(
    actor: Layers,
    critic: Layers,
    actor_in_scale: Tensor | None,
    u_max: Tensor,
    critic_in_scale: Tensor | None,
    action_scale: Tensor | None,
    obs: Tensor,
    critic_activation: str = "relu",
) -> tuple[list[Tensor], Tensor]:
    """Gradients of ``-sum_r mean_B Q_r(s, mu_r(s))`` with respect to the actor.

    The critic (hidden layers of ``critic_activation``) is only differentiated with respect
    to its action input (it enters at layer 1, so layer 0 needs no backward pass); the
    actor is relu. ``u_max (R, 1, 1)`` [m/s^2].
    Returns the actor's gradients and the objective ``mean_B Q(s, mu(s))`` ``(R,)``.
    """
    xa = obs if actor_in_scale is None else obs * actor_in_scale
    pre, a_inputs = mlp_forward(actor, xa, None)
    t = torch.tanh(pre)
    mu = t * u_max
    xc = obs if critic_in_scale is None else obs * critic_in_scale
    a = mu if action_scale is None else mu * action_scale
    q, c_inputs = mlp_forward(critic, xc, a, critic_activation)
    d_q = torch.full_like(q, -1.0 / q.shape[1])
    # at layer 1's output
    _, d_out1 = backward(critic, c_inputs, d_q, False, 2, critic_activation)
    assert d_out1 is not None
    if len(critic) > 2:
        d_out1 = activation_grad(d_out1, c_inputs[2], critic_activation)
    w1 = critic[1][0]
    d_a = torch.bmm(d_out1, w1[:, -1:].transpose(1, 2))  # the action's row of W_1 only
    if action_scale is not None:
        d_a = d_a * action_scale
    d_pre = d_a * u_max * (1.0 - t * t)
    grads, _ = backward(actor, a_inputs, d_pre)
    return grads, q.float().mean(dim=(1, 2))


def adam_step(
    params: Sequence[Tensor],
    grads: Sequence[Tensor],
    state: dict[str, list[Tensor]],
    lr: float,
    fused: bool,
) -> None:
    """One Adam step (PyTorch's defaults: betas 0.9/0.999, eps 1e-8) in place.

    ``state`` holds ``exp_avg``, ``exp_avg_sq`` and ``step`` lists (one tensor per
    parameter); ``fused`` picks PyTorch's fused kernel, else its ``foreach`` one. With
    ``fused`` the ``step`` list holds one shared 0-dim tensor (every parameter takes every
    step), advanced once before the kernel runs as :func:`torch.optim.adam.adam` runs it:
    PyTorch advances 0-dim CPU step tensors one by one, about a third of the step's time
    for the platoon preset's small networks. The values are bit for bit PyTorch's
    (``tests/test_grads.py``).
    """
    with torch.no_grad():
        if fused:
            state["step"][0].add_(1.0)  # the one tensor every entry is
            torch._fused_adam_(
                list(params),
                list(grads),
                state["exp_avg"],
                state["exp_avg_sq"],
                [],
                state["step"],
                amsgrad=False,
                lr=lr,
                beta1=0.9,
                beta2=0.999,
                weight_decay=0.0,
                eps=1e-8,
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )
            return
        adam(
            list(params),
            list(grads),
            state["exp_avg"],
            state["exp_avg_sq"],
            [],
            state["step"],
            foreach=None if fused else True,
            fused=True if fused else None,
            amsgrad=False,
            beta1=0.9,
            beta2=0.999,
            lr=lr,
            weight_decay=0.0,
            eps=1e-8,
            maximize=False,
        )
