"""The trained steps of an FH-DDPG ensemble: per-step weights, checkpoints, policies.

Backward induction trains step ``k`` from a fresh start (the run's initial
weights, or the trained step ``k+1`` with ``weight_transfer``) against target
networks frozen to the trained step ``k+1`` (docs/fhddpg.md §1). A
:class:`StepStore` keeps the initial weights and every trained step on the CPU,
one tensor ``(R, K-1, ...)`` per parameter, named ``actor.{layer}.weight``,
``critic.{layer}.bias``, ...: the checkpoint format of a step. Members are
stored in the ensemble's padded layout; a single member's state is unpadded, so
it does not depend on the ensemble it was trained in. With ``target_norm`` the
store also keeps ``critic.value_affine`` ``(R, K-1, 2)``: each step's
``(scale, shift)``, the critic's true value being ``scale * output + shift``
(docs/fhddpg.md §14), and with ``budget="adaptive"`` ``budget.updates`` ``(R, K-1)``: the
updates each member used at each step (docs/fhddpg.md §16).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np
import torch
from torch import Tensor

from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.fhddpg.members import Ensemble
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, Layers
from v2xplatoon.fhddpg.policy import FHDDPGPolicy
from v2xplatoon.fhddpg.update import EnsembleUpdate

__all__ = ["StepStore", "named_layers", "VALUE_AFFINE", "UPDATES"]

VALUE_AFFINE = "critic.value_affine"
"""Store and checkpoint key of the per-step ``(scale, shift)`` of the critics (``target_norm``)."""
UPDATES = "budget.updates"
"""Store and checkpoint key of the updates each member used at each step (``budget="adaptive"``,
docs/fhddpg.md §16)."""


def named_layers(actor: EnsembleActor, critic: EnsembleCritic) -> Iterator[tuple[str, Tensor]]:
    """``(name, stacked parameter)`` of both networks, in the checkpoint's naming."""
    for kind, net in (("actor", actor), ("critic", critic)):
        for i, (w, b) in enumerate(net.stacked()):
            yield f"{kind}.{i}.weight", w
            yield f"{kind}.{i}.bias", b


class StepStore:
    """Weights of steps ``0 .. K-2`` of every member of ``engine``'s networks.

    The initial weights are those of ``engine``'s online networks when the store is built.
    """

    def __init__(self, ensemble: Ensemble, engine: EnsembleUpdate, config: FHDDPGConfig) -> None:
        self.ensemble, self.engine, self.config = ensemble, engine, config
        online = dict(named_layers(engine.actor, engine.critic))
        self._initial = {name: t.detach().clone() for name, t in online.items()}
        steps = max(ensemble.horizon - 1, 0)
        self._weights = {
            name: torch.zeros((len(ensemble), steps, *t.shape[1:])) for name, t in online.items()
        }
        if config.target_norm != "none":  # identity until a step is fitted
            self._weights[VALUE_AFFINE] = torch.tensor([1.0, 0.0]).repeat(len(ensemble), steps, 1)
        if config.budget == "adaptive":
            self._weights[UPDATES] = torch.zeros((len(ensemble), steps), dtype=torch.int64)
        self._done: dict[int, set[int]] = {}  # step -> members trained or loaded there
        self.start_from_own = False
        """Whether step ``k`` starts from its own stored weights (pass 2 of
        ``rollout_init="pass1"``: pass 1's step ``k``)."""

    # --- the networks of a step -------------------------------------------------------------
    def _start_source(self, k: int) -> int | None:
        """The stored step whose weights start step ``k`` (``None``: the initial weights):
        ``k`` itself when :attr:`start_from_own` (its weights of the pass before), else
        ``k+1`` with weight transfer."""
        if self.start_from_own:
            return k
        if self.config.weight_transfer and k + 1 <= self.ensemble.horizon - 2:
            return k + 1
        return None

    def load_start(self, k: int) -> None:
        """Online networks := the start of step ``k``; targets := trained step ``k+1``."""
        trained_next = k + 1 <= self.ensemble.horizon - 2
        source = self._start_source(k)
        eng = self.engine
        with torch.no_grad():
            for name, p in named_layers(eng.actor, eng.critic):
                p.copy_(self._initial[name] if source is None else self._weights[name][:, source])
            if trained_next:
                for name, p in named_layers(eng.target_actor, eng.target_critic):
                    p.copy_(self._weights[name][:, k + 1])

    def value_affine(self, k: int) -> Tensor | None:
        """Step ``k``'s ``(R, 2)`` ``(scale, shift)``; ``None`` without ``target_norm``."""
        affine = self._weights.get(VALUE_AFFINE)
        return None if affine is None else affine[:, k]

    def set_value_affine(self, k: int, affine: Tensor) -> None:
        """Step ``k``'s ``(scale, shift)`` := ``affine (R, 2)``, after :meth:`load_start`.

        With weight transfer the online critic holds step ``k+1``'s weights (or, with
        :attr:`start_from_own`, step ``k``'s of the pass before); its last layer is
        rescaled so that it represents the same true values under the new
        ``(scale, shift)``: ``out' = (s_old * out + h_old - h_k) / s_k``.
        """
        store = self._weights[VALUE_AFFINE]
        source = self._start_source(k)
        if source is not None:
            old = store[:, source].clone()
            device = self.engine.critic.stacked()[-1][0].device
            ratio = (old[:, 0] / affine[:, 0]).to(device).view(-1, 1, 1)
            offset = ((old[:, 1] - affine[:, 1]) / affine[:, 0]).to(device).view(-1, 1, 1)
            w, b = self.engine.critic.stacked()[-1]
            with torch.no_grad():
                w.mul_(ratio)
                b.mul_(ratio).add_(offset)
        store[:, k] = affine

    def save(
        self, k: int, engine: EnsembleUpdate | None = None, members: list[int] | None = None
    ) -> None:
        """Step ``k`` := the online networks (in place: policies with ``copy=False`` see it).

        ``engine`` (default: the store's) holds ``members`` (default: all), row ``j`` member
        ``members[j]``: the engine of the members still training an adaptive step
        (:meth:`EnsembleUpdate.select`).
        """
        eng = self.engine if engine is None else engine
        with torch.no_grad():
            for name, p in named_layers(eng.actor, eng.critic):
                if members is None:
                    self._weights[name][:, k] = p.detach().to("cpu", torch.float32)
                else:
                    self._weights[name][members, k] = p.detach().to("cpu", torch.float32)

    def set_updates(self, k: int, updates: Tensor) -> None:
        """The updates ``(R,)`` every member used at step ``k`` (``budget="adaptive"``)."""
        self._weights[UPDATES][:, k] = updates

    def updates(self, k: int) -> Tensor | None:
        """``(R,)`` updates of step ``k``; ``None`` without the adaptive budget."""
        used = self._weights.get(UPDATES)
        return None if used is None else used[:, k].clone()

    def mark_trained(self, k: int) -> None:
        """Record that every member has step ``k``."""
        self._done[k] = set(range(len(self.ensemble)))

    def reset_trained(self) -> None:
        """Mark every step pending again, keeping the weights (pass 2 overwrites them)."""
        self._done = {}

    # --- which steps are done ---------------------------------------------------------------
    @property
    def trained_steps(self) -> list[int]:
        """Steps trained (or loaded for every member) so far, ascending."""
        r = len(self.ensemble)
        return sorted(k for k, done in self._done.items() if len(done) == r)

    @property
    def pending_steps(self) -> list[int]:
        """Steps still to train, in training order (``K-2`` down to 0)."""
        done = set(self.trained_steps)
        return [k for k in range(self.ensemble.horizon - 2, -1, -1) if k not in done]

    def check_step(self, k: int) -> None:
        """``ValueError`` unless ``k`` is a trainable step ``0 .. K-2``."""
        if not (isinstance(k, int | np.integer) and 0 <= k <= self.ensemble.horizon - 2):
            raise ValueError(f"k: trainable steps are 0..{self.ensemble.horizon - 2}, got {k!r}")

    def _check_member(self, member: int) -> None:
        if not 0 <= member < len(self.ensemble):
            raise ValueError(f"member: must be in 0..{len(self.ensemble) - 1}, got {member}")

    # --- checkpoints ------------------------------------------------------------------------
    def get_step_state(self, k: int, member: int | None = None) -> dict[str, Tensor]:
        """Weights at trained step ``k``: name -> CPU tensor.

        With ``member=None`` the ensemble's stacked tensors ``(R, ...)`` (padded layout);
        with a member index that member's own unpadded tensors (no ``R`` axis).
        """
        if k not in self.trained_steps:
            raise ValueError(f"k: step {k} is not trained; trained: {self.trained_steps}")
        if member is None:
            return {name: t[:, k].clone() for name, t in self._weights.items()}
        self._check_member(member)
        d = self.ensemble.obs_dims[member]
        return {
            name: (t[member, k, :d] if name.endswith(".0.weight") else t[member, k]).clone()
            for name, t in self._weights.items()
        }

    def set_step_state(
        self, k: int, state: Mapping[str, Tensor], member: int | None = None
    ) -> None:
        """Install weights of step ``k`` from :meth:`get_step_state` (same ``member`` argument).

        A step counts as trained once every member has it.
        """
        self.check_step(k)
        if set(state) != set(self._weights):
            missing, extra = (
                sorted(set(self._weights) - set(state)),
                sorted(set(state) - set(self._weights)),
            )
            raise ValueError(
                f"step state: missing {missing}, unexpected {extra} (a checkpoint of another "
                "run or configuration; delete it to retrain that step)"
            )
        if member is not None:
            self._check_member(member)
        d = None if member is None else self.ensemble.obs_dims[member]
        targets = {}
        for name, t in self._weights.items():
            dest = t[:, k] if member is None else t[member, k]
            if d is not None and name.endswith(".0.weight"):
                dest = dest[:d]
            got = state[name]
            if not isinstance(got, Tensor) or tuple(got.shape) != tuple(dest.shape):
                shape = tuple(got.shape) if isinstance(got, Tensor) else type(got).__name__
                raise ValueError(
                    f"step state: {name} has shape {shape}, expected {tuple(dest.shape)} (a "
                    "checkpoint of other members or another configuration; delete it to "
                    "retrain that step)"
                )
            targets[name] = dest
        for name, dest in targets.items():
            dest.copy_(state[name])
        members = range(len(self.ensemble)) if member is None else [member]
        self._done.setdefault(k, set()).update(members)

    # --- policies ---------------------------------------------------------------------------
    def policy(self, member: int, copy: bool = True, critics: bool = True) -> FHDDPGPolicy:
        """The time-indexed policy of ``member`` from the stored steps.

        ``copy=False`` returns views of the store (cheap, used by the eval hook).
        """
        d = self.ensemble.obs_dims[member]

        def layers(kind: str, count: int) -> Layers:
            out: Layers = []
            for i in range(count):
                w = self._weights[f"{kind}.{i}.weight"][member]
                b = self._weights[f"{kind}.{i}.bias"][member]
                w = w[:, :d] if i == 0 else w
                out.append((w.clone(), b.clone()) if copy else (w, b))
            return out

        actor, critic = self.engine.actor, self.engine.critic
        in_scale = None if actor.input_scale is None else actor.input_scale[member, 0, :d]
        a_scale = critic.action_input_scale
        task = self.ensemble.members[member].task
        p = task.params
        return FHDDPGPolicy(
            task.ssdp,
            task.vehicle,
            p.n_vehicles,
            self.ensemble.horizon,
            layers("actor", len(actor.layers)),
            layers("critic", len(critic.layers)) if critics else None,
            (p.u_min, p.u_max),
            (p.alpha, p.beta, p.reward_scale),
            None if in_scale is None else in_scale.cpu().clone(),
            None if a_scale is None else float(a_scale[member]),
            self.config.to_dict(),
            self._member_affine(member, copy) if critics else None,
            critic.activation,
        )

    def _member_affine(self, member: int, copy: bool) -> Tensor | None:
        affine = self._weights.get(VALUE_AFFINE)
        if affine is None:
            return None
        return affine[member].clone() if copy else affine[member]
