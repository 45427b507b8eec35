"""A trained FH-DDPG policy: one actor (and critic) per decision step (docs/fhddpg.md §1).

:class:`FHDDPGPolicy` implements the :class:`~v2xplatoon.sim.rollout.Controller`
protocol: ``act(obs (B, d), k) -> (B,)`` with numpy in and out on the CPU.
Step ``K-1`` is the myopic step: ``mu_{K-1} = 0`` and ``Q_{K-1}(s, a) = r(s, a)``
(docs/fhddpg.md §2). Weights are stored stacked over steps, ``(K-1, in, out)``.

Files hold ``torch.save`` of plain tensors plus a JSON-able header; loading
(``weights_only``) checks the format, the shapes against the header and,
optionally, the expected SSDP, horizon and config, raising ``ValueError``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from v2xplatoon.fhddpg.networks import (
    QUADRATIC_OUTPUTS,
    Layers,
    actor_forward,
    check_activation,
    critic_forward,
)
from v2xplatoon.io import atomic_write, load_torch
from v2xplatoon.sim import dynamics
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = ["FHDDPGPolicy", "POLICY_FORMAT"]

Array = NDArray[np.float64]

POLICY_FORMAT = ("v2xplatoon.fhddpg.policy", 1)
"""(format name, version) written into every policy file."""


class FHDDPGPolicy:
    """Time-indexed actor list of one follower (Controller protocol).

    Parameters
    ----------
    ssdp : SSDP the actors observe.
    vehicle : follower index ``i``.
    n_vehicles : platoon size N (fixes the observation layout).
    horizon : K; actors exist for k = 0..K-2, step K-1 is myopic.
    actor : ``[(W (K-1, in, out), b (K-1, 1, out))]`` stacked over steps.
    critic : same for the critics, or ``None`` (then :meth:`critic_value` raises).
    u_bounds : ``(u_min, u_max)`` [m/s^2]; actions are ``tanh(.) * u_max`` clipped to these.
    reward : ``(alpha, beta, reward_scale)`` of eq13, for ``Q_{K-1} = r``.
    input_scale : optional ``(d,)`` factor applied to observations (``normalize_inputs``).
    action_input_scale : optional factor applied to the critic's action input.
    config : the JSON-able training config, kept in the header.
    value_affine : optional ``(K-1, 2)`` ``(scale, shift)`` per step (``target_norm``): the
        critic's true value is ``scale * output + shift``; ``None`` = the output itself.
    critic_activation : the critics' hidden-layer activation (``FHDDPGConfig.critic_activation``).
    """

    def __init__(
        self,
        ssdp: SSDP | str,
        vehicle: int,
        n_vehicles: int,
        horizon: int,
        actor: Layers,
        critic: Layers | None,
        u_bounds: tuple[float, float],
        reward: tuple[float, float, float],
        input_scale: Tensor | None = None,
        action_input_scale: float | None = None,
        config: Mapping[str, Any] | None = None,
        value_affine: Tensor | None = None,
        critic_activation: str = "relu",
    ) -> None:
        self.critic_activation = check_activation(critic_activation, "critic_activation")
        self.ssdp = get_ssdp(ssdp)
        self.vehicle = int(vehicle)
        self.n_vehicles = int(n_vehicles)
        self.horizon = int(horizon)
        self.obs_dim = self.ssdp.dim(self.vehicle, self.n_vehicles)
        self.actor = actor
        self.critic = critic
        self.u_min, self.u_max = float(u_bounds[0]), float(u_bounds[1])
        self.alpha, self.beta, self.reward_scale = (float(x) for x in reward)
        self.input_scale = input_scale
        self.action_input_scale = action_input_scale
        self.config = dict(config) if config is not None else None
        self.value_affine = value_affine
        if value_affine is not None and tuple(value_affine.shape) != (self.horizon - 1, 2):
            raise ValueError(
                f"value_affine: needs shape ({self.horizon - 1}, 2), "
                f"got {tuple(value_affine.shape)}"
            )
        self._action_scale = torch.full((1, 1, 1), self.u_max)
        _check_layers("actor", actor, self.horizon - 1, self.obs_dim, 0)
        if critic is not None:  # the action joins layer 1 unless the critic is quadratic
            quadratic = int(critic[-1][0].shape[-1]) == QUADRATIC_OUTPUTS
            extra, outputs = (0, QUADRATIC_OUTPUTS) if quadratic else (1, 1)
            _check_layers("critic", critic, self.horizon - 1, self.obs_dim, extra, outputs)
        if input_scale is not None and tuple(input_scale.shape) != (self.obs_dim,):
            raise ValueError(
                f"input_scale: needs shape ({self.obs_dim},), got {tuple(input_scale.shape)}"
            )

    # --- Controller protocol -------------------------------------------------------------
    def act(self, obs: Array, k: int) -> Array:
        """Control input ``(B,)`` [m/s^2] for observations ``(B, d)`` at decision ``k``."""
        x = self._obs_tensor(obs, k)
        if k == self.horizon - 1:
            return np.zeros(x.shape[1])
        with torch.inference_mode():
            a = actor_forward(_at(self.actor, k), x, self._action_scale, self._in_scale())
        return np.clip(a[0, :, 0].double().numpy(), self.u_min, self.u_max)

    def critic_value(self, k: int, obs: Array, action: Array) -> Array:
        """``Q_k(s, a)`` as ``(B,)`` scaled return-to-go (paper Fig 5).

        ``obs`` is ``(B, d)``, ``action`` ``(B,)`` [m/s^2]; at ``k = K-1`` the exact
        myopic value ``r(s, a)`` (eq13, scaled) is returned.
        """
        x = self._obs_tensor(obs, k)
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), self.u_min, self.u_max)
        if a.shape[0] != x.shape[1]:
            raise ValueError(f"action: needs shape ({x.shape[1]},), got {np.shape(action)}")
        if k == self.horizon - 1:
            o = np.asarray(obs, dtype=np.float64)
            return -dynamics.cost(o[:, 0], o[:, 1], a, self.alpha, self.beta) * self.reward_scale
        if self.critic is None:
            raise ValueError("critic_value: this policy was built without critics")
        at = torch.from_numpy(a).float().view(1, -1, 1)
        a_scale = None if self.action_input_scale is None else torch.tensor(self.action_input_scale)
        with torch.inference_mode():
            q = critic_forward(
                _at(self.critic, k), x, at, self._in_scale(), a_scale, self.critic_activation
            )
        value = q[0, :, 0].double().numpy()
        if self.value_affine is not None:  # the critic regressed normalised targets
            scale, shift = (float(v) for v in self.value_affine[k])
            value = value * scale + shift
        return value

    def _obs_tensor(self, obs: Array, k: int) -> Tensor:
        if not 0 <= k < self.horizon:
            raise ValueError(f"k: decision step must be in 0..{self.horizon - 1}, got {k}")
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != self.obs_dim:
            raise ValueError(
                f"obs: needs shape (B, {self.obs_dim}) for SSDP {self.ssdp.name}, got {o.shape}"
            )
        return torch.from_numpy(o).float().unsqueeze(0)

    def _in_scale(self) -> Tensor | None:
        return None if self.input_scale is None else self.input_scale.view(1, 1, -1)

    def set_actor_step(self, k: int, layers: Layers) -> None:
        """Overwrite step ``k``'s actor with unpadded ``[(W (in, out), b (1, out))]`` (in place)."""
        with torch.no_grad():
            for (w_all, b_all), (w, b) in zip(self.actor, layers, strict=True):
                w_all[k].copy_(w)
                b_all[k].copy_(b)

    # --- files --------------------------------------------------------------------------
    @property
    def header(self) -> dict[str, Any]:
        """JSON-able description of the policy (written into its file).

        ``value_affine`` is present only when the critics were trained with ``target_norm``,
        ``critic_activation`` only when it is not relu.
        """
        header: dict[str, Any] = {
            "ssdp": self.ssdp.name,
            "vehicle": self.vehicle,
            "n_vehicles": self.n_vehicles,
            "horizon": self.horizon,
            "obs_dim": self.obs_dim,
            "actor_hidden": [int(w.shape[-1]) for w, _ in self.actor[:-1]],
            "critic_hidden": (
                None if self.critic is None else [int(w.shape[-1]) for w, _ in self.critic[:-1]]
            ),
            "u_bounds": [self.u_min, self.u_max],
            "reward": [self.alpha, self.beta, self.reward_scale],
            "input_scale": None if self.input_scale is None else self.input_scale.tolist(),
            "action_input_scale": self.action_input_scale,
            "config": self.config,
        }
        if self.value_affine is not None:
            header["value_affine"] = self.value_affine.tolist()
        if self.critic_activation != "relu":
            header["critic_activation"] = self.critic_activation
        return header

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the policy atomically (temporary file, then rename)."""
        nets = [("actor", self.actor)] + ([] if self.critic is None else [("critic", self.critic)])
        tensors = {
            f"{kind}.{i}.{n}": t.detach().cpu().contiguous()
            for kind, layers in nets
            for i, pair in enumerate(layers)
            for n, t in zip(("weight", "bias"), pair, strict=True)
        }
        blob = {
            "format": POLICY_FORMAT[0],
            "version": POLICY_FORMAT[1],
            "header": self.header,
            "tensors": tensors,
        }
        atomic_write(path, lambda fh: torch.save(blob, fh))

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        ssdp: str | None = None,
        horizon: int | None = None,
        config: Mapping[str, Any] | None = None,
    ) -> FHDDPGPolicy:
        """Read a policy written by :meth:`save`.

        Raises ``ValueError`` if the file is unreadable or corrupt, of another format,
        its tensors disagree with its header, or it does not match the expected
        ``ssdp`` name, ``horizon`` or training ``config`` (when given).
        """
        blob = load_torch(path, "policy file", "delete it and rerun the command that wrote it")
        if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT[0]:
            raise ValueError(f"policy file {path}: not an FH-DDPG policy file")
        if blob.get("version") != POLICY_FORMAT[1]:
            raise ValueError(
                f"policy file {path}: format version {blob.get('version')!r}, "
                f"this code reads {POLICY_FORMAT[1]}"
            )
        try:
            h, tensors = blob["header"], blob["tensors"]
            actor = _layers_from(tensors, "actor", len(h["actor_hidden"]) + 1)
            critic = (
                None
                if h["critic_hidden"] is None
                else _layers_from(tensors, "critic", len(h["critic_hidden"]) + 1)
            )
            _check_hidden("actor", actor, h["actor_hidden"])
            if critic is not None:
                _check_hidden("critic", critic, h["critic_hidden"])
            scale = h["input_scale"]
            policy = cls(
                h["ssdp"],
                h["vehicle"],
                h["n_vehicles"],
                h["horizon"],
                actor,
                critic,
                tuple(h["u_bounds"]),
                tuple(h["reward"]),
                None if scale is None else torch.tensor(scale, dtype=torch.float32),
                h["action_input_scale"],
                h["config"],
                _affine_from(h.get("value_affine")),
                h.get("critic_activation", "relu"),
            )
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"policy file {path}: missing or malformed entry ({exc!r})") from None
        except ValueError as exc:
            raise ValueError(f"policy file {path}: {exc}") from None
        if policy.obs_dim != h["obs_dim"]:
            raise ValueError(
                f"policy file {path}: SSDP {h['ssdp']} has dim {policy.obs_dim} "
                f"now, the file was trained with {h['obs_dim']}"
            )
        if ssdp is not None and policy.ssdp.name != ssdp:
            raise ValueError(
                f"policy file {path}: trained on SSDP {policy.ssdp.name}, expected {ssdp}"
            )
        if horizon is not None and policy.horizon != horizon:
            raise ValueError(f"policy file {path}: horizon {policy.horizon}, expected {horizon}")
        if config is not None and policy.config != dict(config):
            have, want = policy.config or {}, dict(config)
            diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise ValueError(f"policy file {path}: config differs from the expected one in {diff}")
        return policy


def _affine_from(value: Any) -> Tensor | None:
    return None if value is None else torch.tensor(value, dtype=torch.float32)


def _at(layers: Layers, k: int) -> Layers:
    return [(w[k : k + 1], b[k : k + 1]) for w, b in layers]


def _check_layers(
    name: str,
    layers: Sequence[tuple[Tensor, Tensor]],
    steps: int,
    obs_dim: int,
    extra: int,
    outputs: int = 1,
) -> None:
    if len(layers) < 2:
        raise ValueError(f"{name}: needs at least one hidden layer, got {len(layers) - 1}")
    prev = obs_dim
    for i, (w, b) in enumerate(layers):
        want_in = prev + (extra if i == 1 else 0)
        if w.ndim != 3 or tuple(w.shape[:2]) != (steps, want_in):
            raise ValueError(
                f"{name} layer {i}: weight shape {tuple(w.shape)}, expected "
                f"({steps}, {want_in}, out)"
            )
        if tuple(b.shape) != (steps, 1, w.shape[2]):
            raise ValueError(
                f"{name} layer {i}: bias shape {tuple(b.shape)}, expected "
                f"({steps}, 1, {w.shape[2]})"
            )
        prev = int(w.shape[2])
    if prev != outputs:
        raise ValueError(f"{name}: output width {prev}, expected {outputs}")


def _check_hidden(name: str, layers: Layers, hidden: Sequence[int]) -> None:
    got = [int(w.shape[-1]) for w, _ in layers[:-1]]
    if got != list(hidden):
        raise ValueError(f"{name}: hidden widths {got} disagree with the header's {list(hidden)}")


def _layers_from(tensors: Mapping[str, Tensor], name: str, n: int) -> Layers:
    out: Layers = []
    for i in range(n):
        w, b = tensors[f"{name}.{i}.weight"], tensors[f"{name}.{i}.bias"]
        if not (isinstance(w, Tensor) and isinstance(b, Tensor)):
            raise ValueError(f"{name} layer {i}: not a tensor")
        out.append((w.float(), b.float()))
    extra = sorted(k for k in tensors if k.startswith(f"{name}.") and int(k.split(".")[1]) >= n)
    if extra:
        raise ValueError(f"{name}: unexpected tensors {extra}")
    return out
