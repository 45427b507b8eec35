"""Ensembles of actor and critic MLPs with stacked weights (docs/fhddpg.md §8-9).

``R`` independent networks are one module: layer weights are ``(R, in, out)``
and biases ``(R, 1, out)``, applied with one :func:`torch.baddbmm`, so an update
of all members costs one kernel per layer instead of ``R``. Members whose
observations are narrower than the widest are zero-padded; the padded rows of
the first layer start at 0 and, because their inputs are 0, get exactly zero
gradient, so they stay 0 and the member computes what it would alone.

Initialisation follows the paper (Table 2, from DDPG): hidden layers
``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for weights and biases, with each
member's *true* fan-in (not the padded width), and the output layer
``U(-3e-3, 3e-3)``. Each member's initial weights are drawn from its own
:class:`torch.Generator` in a fixed order, so they do not depend on the
ensemble it is part of.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from v2xplatoon.fhddpg.config import ACTIVATIONS

__all__ = [
    "EnsembleLinear",
    "EnsembleActor",
    "EnsembleCritic",
    "Layers",
    "draw_mlp",
    "draw_initial",
    "mlp_forward",
    "actor_forward",
    "critic_forward",
    "FINAL_INIT",
    "QUADRATIC_OUTPUTS",
    "ACTIVATIONS",
    "check_activation",
    "activate",
    "activation_grad",
]

FINAL_INIT = 3e-3
"""Half-width of the output layer's uniform initialisation (Table 2)."""

Layers = list[tuple[Tensor, Tensor]]
"""``[(weight (R, in, out), bias (R, 1, out)), ...]`` from input to output."""


def check_activation(activation: str, name: str = "activation") -> str:
    """``activation`` if it is one of :data:`ACTIVATIONS`, else ``ValueError`` naming ``name``."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"{name}: must be one of {list(ACTIVATIONS)}, got {activation!r}")
    return activation


def activate(h: Tensor, activation: str = "relu") -> Tensor:
    """``activation(h)`` in place (``h`` is a layer's fresh pre-activation)."""
    if activation == "relu":
        return torch.relu_(h)
    if activation == "elu":
        return nn.functional.elu_(h)
    if activation == "tanh":
        return torch.tanh_(h)
    check_activation(activation)  # raises ValueError for an unknown name
    raise AssertionError(f"activation {activation!r} has no implementation")


def activation_grad(d: Tensor, h: Tensor, activation: str = "relu") -> Tensor:
    """``d * f'(z)`` from the activation's output ``h = f(z)``: relu ``[h > 0]``, elu
    ``1`` for ``h > 0`` else ``h + 1``, tanh ``1 - h^2`` (each derivative is a function of
    the output, which is all the hand-written gradients keep)."""
    if activation == "relu":
        return torch.ops.aten.threshold_backward(d, h, 0.0)
    if activation == "elu":
        return d * torch.where(h > 0, 1.0, h + 1.0)
    if activation == "tanh":
        return d * (1.0 - h * h)
    check_activation(activation)  # raises ValueError for an unknown name
    raise AssertionError(f"activation {activation!r} has no implementation")


class EnsembleLinear(nn.Module):
    """``R`` affine maps at once: ``(R, B, in) -> (R, B, out)``."""

    def __init__(
        self, members: int, in_features: int, out_features: int, device: torch.device | str = "cpu"
    ) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(members, in_features, out_features, device=device))
        self.bias = nn.Parameter(torch.zeros(members, 1, out_features, device=device))

    def forward(self, x: Tensor) -> Tensor:
        """``x (R, B, in) -> (R, B, out)``."""
        return torch.baddbmm(self.bias, x, self.weight)


def draw_mlp(generator: torch.Generator, fan_ins: Sequence[int], widths: Sequence[int]) -> Layers:
    """Draw one member's unpadded layers ``[(W (in, out), b (1, out)), ...]`` on CPU.

    ``fan_ins[l]`` is the true input width of layer ``l`` and ``widths[l]`` its
    output width; the last layer is the output layer (``U(-3e-3, 3e-3)``).
    Draw order (weight then bias, layer by layer) is fixed: it defines the weights.
    """
    layers: Layers = []
    last = len(widths) - 1
    for i, (fan_in, width) in enumerate(zip(fan_ins, widths, strict=True)):
        bound = FINAL_INIT if i == last else 1.0 / math.sqrt(fan_in)
        w = (torch.rand(fan_in, width, generator=generator, dtype=torch.float32) * 2 - 1) * bound
        b = (torch.rand(1, width, generator=generator, dtype=torch.float32) * 2 - 1) * bound
        layers.append((w, b))
    return layers


def mlp_forward(
    layers: Sequence[tuple[Tensor, Tensor]],
    x: Tensor,
    extra: Tensor | None,
    activation: str = "relu",
) -> tuple[Tensor, list[Tensor]]:
    """Shared trunk on ``x (R, B, in)``: ``activation`` (:data:`ACTIVATIONS`) after every
    layer but the last; ``extra`` joins at layer 1.

    Returns the output layer's pre-activation ``(R, B, out)`` and every layer's input
    (``inputs[i]``: for ``i >= 1`` the previous layer's activated output, with ``extra``
    appended at layer 1), which the hand-written gradients (:mod:`.grads`) need.
    """
    inputs, h = [], x
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        if i == 1 and extra is not None:
            h = torch.cat([h, extra], dim=-1)
        inputs.append(h)
        if w.shape[-1] == 1:  # an output unit: mul-sum beats a 1-column bmm by ~3x on CPU
            h = (h * w.transpose(-1, -2)).sum(dim=-1, keepdim=True) + b
        else:
            h = torch.baddbmm(b, h, w)
        if i < last:
            h = activate(h, activation)  # in place: the layer output is a fresh tensor
    return h, inputs


def _mlp(
    layers: Sequence[tuple[Tensor, Tensor]],
    x: Tensor,
    extra: Tensor | None,
    activation: str = "relu",
) -> Tensor:
    """:func:`mlp_forward`'s output only."""
    return mlp_forward(layers, x, extra, activation)[0]


def actor_forward(
    layers: Sequence[tuple[Tensor, Tensor]],
    obs: Tensor,
    action_scale: Tensor,
    input_scale: Tensor | None = None,
) -> Tensor:
    """Deterministic actions ``tanh(MLP(obs)) * u_max``.

    Parameters
    ----------
    layers : ``[(W (R, in, out), b (R, 1, out))]``
    obs : (R, B, D) observations (zero-padded columns for narrower members).
    action_scale : (R, 1, 1) u_max per member [m/s^2].
    input_scale : optional (R, 1, D) factor applied to ``obs`` first.

    Returns
    -------
    (R, B, 1) actions [m/s^2].
    """
    x = obs if input_scale is None else obs * input_scale
    return torch.tanh(_mlp(layers, x, None)) * action_scale


QUADRATIC_OUTPUTS = 3
"""Output width of a critic quadratic in the action: ``(v, g, c)`` per state."""


def critic_forward(
    layers: Sequence[tuple[Tensor, Tensor]],
    obs: Tensor,
    action: Tensor,
    input_scale: Tensor | None = None,
    action_input_scale: Tensor | None = None,
    activation: str = "relu",
) -> Tensor:
    """Q-values ``(R, B, 1)`` of ``obs (R, B, D)`` and ``action (R, B, 1)``.

    ``activation`` is the hidden layers' (:data:`ACTIVATIONS`). The form follows from the
    output width. One output (Table 2): ``obs`` enters layer 0, the action joins layer 1.
    :data:`QUADRATIC_OUTPUTS` outputs: the MLP sees ``obs`` only and
    ``Q = v(s) + g(s) a - softplus(c(s)) a^2 / 2``, concave in the (scaled) action ``a``
    with its maximum at ``g / softplus(c)`` (docs/fhddpg.md §14).
    """
    x = obs if input_scale is None else obs * input_scale
    a = action if action_input_scale is None else action * action_input_scale
    if layers[-1][0].shape[-1] == QUADRATIC_OUTPUTS:
        v, g, c = _mlp(layers, x, None, activation).unbind(dim=-1)
        q = v + g * a[..., 0] - 0.5 * nn.functional.softplus(c) * a[..., 0].square()
        return q.unsqueeze(-1)
    return _mlp(layers, x, a, activation)


class _EnsembleMLP(nn.Module):
    """Common parts: stacked layers, per-member true input widths, member loading."""

    def __init__(
        self,
        obs_dims: Sequence[int],
        hidden: Sequence[int],
        extra_at_1: int,
        device: torch.device | str,
        outputs: int = 1,
    ) -> None:
        super().__init__()
        self.obs_dims = tuple(int(d) for d in obs_dims)
        self.hidden = tuple(int(h) for h in hidden)
        self.outputs = int(outputs)
        width = max(self.obs_dims)
        widths = [*self.hidden, self.outputs]
        ins = [width, *self.hidden]
        ins[1] += extra_at_1
        self._extra = extra_at_1
        self.layers = nn.ModuleList(
            EnsembleLinear(len(self.obs_dims), i, o, device)
            for i, o in zip(ins, widths, strict=True)
        )

    @property
    def members(self) -> int:
        """Ensemble size R."""
        return len(self.obs_dims)

    def true_fan_ins(self, member: int) -> list[int]:
        """Unpadded input width of every layer for ``member``."""
        ins = [self.obs_dims[member], *self.hidden]
        ins[1] += self._extra
        return ins

    def widths(self) -> list[int]:
        """Output width of every layer."""
        return [*self.hidden, self.outputs]

    def stacked(self) -> Layers:
        """``[(W, b)]`` of all members (the parameters themselves, not copies)."""
        return [(lin.weight, lin.bias) for lin in self.layers]  # type: ignore[misc]

    @torch.no_grad()
    def load_member(self, member: int, layers: Layers) -> None:
        """Write one member's unpadded layers (e.g. from :func:`draw_mlp`), zero-padding layer 0."""
        d = self.obs_dims[member]
        for i, (lin, (w, b)) in enumerate(zip(self.layers, layers, strict=True)):
            weight: Tensor = lin.weight  # type: ignore[assignment]
            bias: Tensor = lin.bias  # type: ignore[assignment]
            if i == 0:
                weight[member].zero_()
                weight[member, :d] = w.to(weight)
            else:
                weight[member] = w.to(weight)
            bias[member] = b.to(bias)

    def select(self, rows: Sequence[int]) -> _EnsembleMLP:
        """A copy holding only members ``rows`` (ascending), their weights and input factors
        copied, the padded width kept (docs/fhddpg.md §16)."""
        sub = copy.deepcopy(self)
        device = self.stacked()[0][0].device
        idx = torch.as_tensor(list(rows), dtype=torch.long, device=device)
        for lin in sub.layers:
            assert isinstance(lin, EnsembleLinear)
            lin.weight = nn.Parameter(lin.weight.detach().index_select(0, idx))
            lin.bias = nn.Parameter(lin.bias.detach().index_select(0, idx))
        sub.obs_dims = tuple(self.obs_dims[i] for i in rows)
        for name in ("input_scale", "action_input_scale", "action_scale"):
            factor = getattr(self, name, None)
            if factor is not None:
                setattr(sub, name, factor.index_select(0, idx.to(factor.device)))
        return sub

    def member_layers(self, member: int) -> Layers:
        """Detached CPU copies of one member's unpadded layers ``[(W (in, out), b (1, out))]``."""
        d = self.obs_dims[member]
        out: Layers = []
        for i, (w, b) in enumerate(self.stacked()):
            wm = w.detach()[member]
            out.append(((wm[:d] if i == 0 else wm).cpu().clone(), b.detach()[member].cpu().clone()))
        return out


class EnsembleActor(_EnsembleMLP):
    """``R`` actors ``mu(s) = tanh(MLP(s)) * u_max`` (relu hidden layers, Table 2)."""

    def __init__(
        self,
        obs_dims: Sequence[int],
        hidden: Sequence[int],
        action_scale: Sequence[float],
        input_scale: Tensor | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(obs_dims, hidden, 0, device)
        self.register_buffer(
            "action_scale",
            torch.tensor(list(action_scale), dtype=torch.float32, device=device).view(-1, 1, 1),
        )
        self.input_scale = None if input_scale is None else input_scale.to(device)

    def forward(self, obs: Tensor) -> Tensor:
        """``obs (R, B, D) -> actions (R, B, 1)`` [m/s^2]."""
        scale: Tensor = self.action_scale  # type: ignore[assignment]
        return actor_forward(self.stacked(), obs, scale, self.input_scale)


class EnsembleCritic(_EnsembleMLP):
    """``R`` critics ``Q(s, a)``: state to the first hidden layer, action joins the second;
    with ``quadratic`` the MLP sees the state only and Q is quadratic in the action
    (:func:`critic_forward`); ``activation`` of the hidden layers from :data:`ACTIVATIONS`."""

    def __init__(
        self,
        obs_dims: Sequence[int],
        hidden: Sequence[int],
        input_scale: Tensor | None = None,
        action_input_scale: Tensor | None = None,
        device: torch.device | str = "cpu",
        quadratic: bool = False,
        activation: str = "relu",
    ) -> None:
        check_activation(activation)
        if quadratic:
            super().__init__(obs_dims, hidden, 0, device, QUADRATIC_OUTPUTS)
        else:
            super().__init__(obs_dims, hidden, 1, device)
        self.activation = activation
        self.input_scale = None if input_scale is None else input_scale.to(device)
        self.action_input_scale = (
            None if action_input_scale is None else action_input_scale.to(device)
        )

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """``obs (R, B, D), action (R, B, 1) -> Q (R, B, 1)``."""
        return critic_forward(
            self.stacked(), obs, action, self.input_scale, self.action_input_scale, self.activation
        )


def draw_initial(
    actor: EnsembleActor, critic: EnsembleCritic, generators: Sequence[torch.Generator]
) -> None:
    """Load every member's initial weights: member ``r``'s actor, then its critic, from
    ``generators[r]`` (:func:`draw_mlp`'s order)."""
    for r, gen in enumerate(generators):
        actor.load_member(r, draw_mlp(gen, actor.true_fan_ins(r), actor.widths()))
        critic.load_member(r, draw_mlp(gen, critic.true_fan_ins(r), critic.widths()))
