"""Batched-ensemble FH-DDPG trainer: backward induction over the steps (docs/fhddpg.md).

FH-DDPG trains one actor ``mu_k`` and one critic ``Q_k`` per decision step.
Step ``K-1`` is myopic (``mu_K-1 = 0``, ``Q_K-1 = r``). For ``k = K-2 .. 0`` the
networks restart from the run's initial weights (or from step ``k+1`` with
``weight_transfer``) with fresh Adam states, the targets are frozen to the
trained step ``k+1`` (gamma = 1, no soft update) and "DDPG-FT" runs ``E``
episodes; one episode = one transition per member (:mod:`.sampling`) and one
update on a minibatch (from the replay buffer, or the episode's fresh batch):
one critic step on ``(y - Q_k(s, a))^2``, one actor step on ``-Q_k(s, mu_k(s))``.

``R`` members - ``(VehicleTask, seed)`` pairs, possibly of different SSDPs -
train as one ensemble (:mod:`.members`, :mod:`.update`) and every member gets
exactly the update it would get alone; its randomness comes from its seed
only, so resuming at step ``k`` equals the uninterrupted run.

Two options beyond the paper (docs/fhddpg.md §14): ``target_norm="std"`` fits
each step's ``(scale, shift)`` to a fresh batch of its targets before it trains;
``start_states="rollout"`` trains a second backward pass from start states in the
box of roll-outs of the first pass's policies (:meth:`FHDDPGTrainer.begin_second_pass`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from v2xplatoon.fhddpg.budget import StepBudget
from v2xplatoon.fhddpg.buffer import ReplayBuffer
from v2xplatoon.fhddpg.config import COMPILE_MIN_MEMBERS, FHDDPGConfig
from v2xplatoon.fhddpg.members import (
    Ensemble,
    Member,
    budget_rng,
    input_scale,
    norm_rng,
    prepass_action_rng,
    prepass_rng,
    rollout_rng,
    step_rng,
)
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.policy import FHDDPGPolicy
from v2xplatoon.fhddpg.sampling import Episode, Net, Sampler
from v2xplatoon.fhddpg.starts import (
    Recording,
    RolloutBox,
    UniformPolicy,
    ZeroPolicy,
    box_ranges,
    record_rollouts,
)
from v2xplatoon.fhddpg.store import StepStore
from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.sim.leader import PreviewLeader, has_memory
from v2xplatoon.sim.task import VehicleTask

__all__ = ["StepMetrics", "FHDDPGTrainer", "ProgressFn", "EvalHook"]

ProgressFn = Callable[[int, int], None]
"""``progress(k, episode)`` after every episode (1-based) of step ``k``; keep it cheap."""
EvalHook = Callable[[int, Sequence[FHDDPGPolicy]], None]
"""``hook(episode, policies)`` every ``eval_every`` episodes of the step it is given to, one
policy per member (that step's current actor, the trained later steps; the policies share the
trainer's memory)."""


_StepSetup = tuple[
    ReplayBuffer | None, EvalHook | None, list[FHDDPGPolicy], list[np.random.Generator]
]
"""What :meth:`FHDDPGTrainer._step_setup` returns."""


@dataclass(frozen=True)
class StepMetrics:
    """Training statistics of one step, per member, averaged over its last tenth of updates."""

    k: int
    """Decision step."""
    episodes: int
    """Episodes trained (E)."""
    seconds: float
    """Wall time of the step [s] (whole ensemble)."""
    critic_loss: tuple[float, ...]
    """Critic mean squared error (in scaled-return units squared; with ``target_norm``
    in the step's normalised units)."""
    actor_objective: tuple[float, ...]
    """Mean ``Q_k(s, mu_k(s))`` on the actor's batches (critic output units)."""
    q_mean: tuple[float, ...]
    """Mean ``Q_k(s, a)`` on the critic's batches (critic output units)."""
    updates: tuple[int, ...] | None = None
    """Updates each member trained (``budget="adaptive"``, each averaged over the last
    tenth of its own); ``None``: all of them ``episodes``."""

    @classmethod
    def of(
        cls,
        k: int,
        episodes: int,
        start: float,
        means: Any,
        updates: tuple[int, ...] | None = None,
    ) -> StepMetrics:
        """Step ``k``'s metrics from ``means (3, R)`` (critic loss, actor objective, Q mean per
        member), timed from ``start`` (a ``time.perf_counter()`` reading)."""
        loss, objective, q = (tuple(row.tolist()) for row in means)
        return cls(k, episodes, time.perf_counter() - start, loss, objective, q, updates)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per member, ready for a CSV writer."""
        used = self.updates or (self.episodes,) * len(self.critic_loss)
        return [
            {
                "member": m,
                "k": self.k,
                "episodes": self.episodes,
                "updates": u,
                "seconds": self.seconds,
                "critic_loss": c,
                "actor_objective": a,
                "q_mean": q,
            }
            for m, (c, a, q, u) in enumerate(
                zip(self.critic_loss, self.actor_objective, self.q_mean, used, strict=True)
            )
        ]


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
    With ``start_states="rollout"`` the runner then calls :meth:`begin_second_pass`
    and does the same for pass 2 (``pending_steps`` are then pass 2's).
    """

    def __init__(
        self, members: Sequence[Member | tuple[VehicleTask, int]], config: FHDDPGConfig
    ) -> None:
        self.ensemble = Ensemble.of(members)
        self.members = list(self.ensemble.members)
        self.config = config
        self.horizon: int = self.ensemble.horizon
        if config.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("FHDDPGConfig.device: 'cuda' requested but CUDA is not available")
        self.device = torch.device(config.device)
        self._engine = _build_engine(self.ensemble, config, self.device)
        self._store = StepStore(self.ensemble, self._engine, config)
        self._sampler = Sampler(self.ensemble, config, self.device)
        self._second_pass = False
        if config.rollout_others == "joint":
            self._sampler.start_boxes = self._first_pass_boxes()

    # --- passes (start_states="rollout") -----------------------------------------------------
    @property
    def passes(self) -> int:
        """Backward passes of the run: 2 with ``start_states="rollout"``, else 1."""
        return self.config.passes

    @property
    def second_pass(self) -> bool:
        """Whether pass 2 has begun (:meth:`begin_second_pass`)."""
        return self._second_pass

    @property
    def start_boxes(self) -> list[RolloutBox] | None:
        """Per member, the start-state box of the current pass: ``None`` while pass 1 sweeps
        ``config.box`` column by column (not with ``rollout_others="joint"``)."""
        boxes = self._sampler.start_boxes
        return None if boxes is None else list(boxes)

    @property
    def steps_done(self) -> int:
        """Steps trained over all passes so far (for progress reports)."""
        return (self.horizon - 1 if self._second_pass else 0) + len(self.trained_steps)

    @property
    def steps_total(self) -> int:
        """Steps to train over all passes."""
        return self.passes * (self.horizon - 1)

    @property
    def _pass_lr_scale(self) -> float:
        """Factor on both learning rates in the current pass (``rollout_lr_scale`` in pass 2)."""
        return self.config.rollout_lr_scale if self._second_pass else 1.0

    def _first_pass_boxes(self) -> list[RolloutBox]:
        """Pass 1's box with the other vehicles' states copied from roll-outs (``rollout_others
        ="joint"``): each member records ``rollout_episodes`` roll-outs from the paper's
        initial state, its own vehicle at ``u = 0`` or, with ``rollout_prepass="uniform"``,
        at uniform inputs (nothing is trained yet), on its own streams."""
        cfg = self.config
        boxes = []
        for m in self.members:
            policy: ZeroPolicy | UniformPolicy = ZeroPolicy(m.task.ssdp)
            if cfg.rollout_prepass == "uniform":
                p = m.task.params
                rng = prepass_action_rng(int(m.seed))
                policy = UniformPolicy(m.task.ssdp, (p.u_min, p.u_max), rng)
            rec = record_rollouts(m.task, policy, prepass_rng(int(m.seed)), cfg.rollout_episodes)
            ranges = box_ranges(m.task, cfg.box)
            widen, leader = cfg.rollout_others_widen, _joint_leader(m.task, cfg, rec)
            sweep = cfg.rollout_own_log == "box"
            box = RolloutBox.of_ranges(ranges, rec.states, widen, rec.channels, leader, sweep)
            boxes.append(box)
        return boxes

    def begin_second_pass(self) -> None:
        """Record roll-outs of the trained pass-1 policies; every step is pending again.

        Each member rolls out its own pass-1 policy ``rollout_episodes`` times from the
        paper's initial state (training leader model, the member's own stream); the
        recorded states set its pass-2 start box (:mod:`.starts`).
        """
        if self.config.start_states != "rollout":
            raise ValueError("begin_second_pass: needs FHDDPGConfig.start_states='rollout'")
        if self._second_pass or self.pending_steps:
            raise ValueError("begin_second_pass: pass 1 must be complete and pass 2 not begun")
        cfg = self.config
        boxes = []
        for i, m in enumerate(self.members):
            policy, rng = self.policy(i, critics=False), rollout_rng(int(m.seed))
            rec = record_rollouts(m.task, policy, rng, cfg.rollout_episodes)
            boxes.append(
                RolloutBox.of(
                    rec.states,
                    cfg.rollout_widen,
                    cfg.rollout_mix,
                    cfg.rollout_centre,
                    cfg.rollout_others,
                    cfg.rollout_others_widen,
                    rec.channels,
                    _joint_leader(m.task, cfg, rec),
                    cfg.rollout_own_log == "box",
                )
            )
        self._sampler.start_boxes = boxes
        self._store.reset_trained()
        self._store.start_from_own = cfg.rollout_init == "pass1"
        self._second_pass = True

    # --- trained steps, checkpoints and policies (kept by the StepStore) ---------------------
    @property
    def trained_steps(self) -> list[int]:
        """Steps trained (or loaded for every member) so far, ascending."""
        return self._store.trained_steps

    @property
    def pending_steps(self) -> list[int]:
        """Steps still to train, in training order (``K-2`` down to 0)."""
        return self._store.pending_steps

    def get_step_state(self, k: int, member: int | None = None) -> dict[str, Tensor]:
        """Weights at trained step ``k`` (see :meth:`StepStore.get_step_state`)."""
        return self._store.get_step_state(k, member)

    def set_step_state(
        self, k: int, state: Mapping[str, Tensor], member: int | None = None
    ) -> None:
        """Install weights of step ``k`` from :meth:`get_step_state` (same ``member`` argument)."""
        self._store.set_step_state(k, state, member)

    def policy(self, member: int, copy: bool = True, critics: bool = True) -> FHDDPGPolicy:
        """The time-indexed policy of ``member`` (all steps must be trained unless ``copy=False``).

        ``copy=False`` returns views of the trainer's storage (cheap, used by the eval hook).
        """
        if copy and self.pending_steps:
            raise ValueError(f"policy: steps {self.pending_steps} are not trained yet")
        return self._store.policy(member, copy, critics)

    def policies(self) -> list[FHDDPGPolicy]:
        """Independent copies of every member's trained policy."""
        return [self.policy(i) for i in range(len(self.members))]

    # --- training ---------------------------------------------------------------------------
    def train(
        self,
        progress: ProgressFn | None = None,
        eval_hook: EvalHook | None = None,
        on_step: Callable[[StepMetrics], None] | None = None,
    ) -> list[StepMetrics]:
        """Train every pending step in backward order; ``on_step`` after each (checkpoint there);
        ``eval_hook`` while step 0 trains (Fig 4)."""
        out = []
        while True:
            for k in self.pending_steps:
                metrics = self.train_step(k, progress, eval_hook if k == 0 else None)
                if on_step is not None:
                    on_step(metrics)
                out.append(metrics)
            if self.passes == 1 or self._second_pass:
                return out
            self.begin_second_pass()

    def train_step(
        self, k: int, progress: ProgressFn | None = None, eval_hook: EvalHook | None = None
    ) -> StepMetrics:
        """Train step ``k`` of every member; steps ``k+1 .. K-2`` must be trained."""
        self._store.check_step(k)
        done = set(self.trained_steps)
        missing = [j for j in range(k + 1, self.horizon - 1) if j not in done]
        if missing:
            raise ValueError(
                f"k: step {k} needs steps {missing} trained first (backward induction)"
            )
        cfg, r, e_total = self.config, len(self.members), self.step_episodes(k)
        start = time.perf_counter()
        self._store.load_start(k)
        target_value = self._true_target_value(k)
        if cfg.target_norm == "std":
            rngs = [norm_rng(int(m.seed), k, self._second_pass) for m in self.members]
            y = self._sampler.target_batch(
                rngs, k, cfg.target_norm_samples, self._engine.act, target_value
            )
            y = y.double().cpu()
            affine = torch.stack([y.std(dim=1).clamp_min(1e-12), y.mean(dim=1)], dim=1)
            self._store.set_value_affine(k, affine.float())
        self._engine.reset_optimizers()
        buffer, hook, hook_policies, rngs = self._step_setup(k, e_total, eval_hook)
        if cfg.budget == "adaptive":
            setup = buffer, hook, hook_policies, rngs
            return self._train_adaptive(k, e_total, start, progress, setup)
        window, sums = max(1, e_total // 10), torch.zeros(3, r, device=self.device)
        episodes = self._sampler.episodes(rngs, k, self._engine.act, target_value, e_total)
        norm = self._store.value_affine(k)
        if norm is not None:
            norm = norm.to(self.device).view(r, 1, 2)
        for e, ep in enumerate(episodes):
            target = ep.target if norm is None else (ep.target - norm[..., 1:]) / norm[..., :1]
            batch = ep.obs, ep.action, target  # fresh: the episode's own transitions
            if buffer is not None:
                buffer.add(obs=ep.obs[:, 0], action=ep.action[:, 0], target=target[:, 0])
                assert ep.minibatch is not None
                mb = buffer.sample(ep.minibatch)
                batch = mb["obs"], mb["action"], mb["target"]
            self._engine.set_lr_factor(_lr_factor(cfg, e, e_total) * self._pass_lr_scale)
            stats = self._engine.update(*batch)
            if e >= e_total - window:
                sums += stats
            if progress is not None:
                progress(k, e + 1)
            if hook is not None and (e + 1) % cfg.eval_every == 0:
                self._store.save(k)  # the hook's policies view the store: show the current actor
                hook(e + 1, hook_policies)
        self._store.save(k)
        self._store.mark_trained(k)
        return StepMetrics.of(k, e_total, start, (sums / window).cpu().double().numpy())

    def _train_adaptive(
        self,
        k: int,
        e_total: int,
        start: float,
        progress: ProgressFn | None,
        setup: _StepSetup,
    ) -> StepMetrics:
        """:meth:`train_step` under the adaptive budget (:mod:`.budget`), after the step's
        networks, targets and optimizers are set up (and ``setup``, :meth:`_step_setup`).

        The members still training form their own engine (:meth:`EnsembleUpdate.select`,
        rebuilt whenever members stop) and sampler (:meth:`Sampler.subset`), so a stopped
        member takes no part in any update, simulation or target pass.
        """
        cfg, r, norm_all = self.config, len(self.members), self._store.value_affine(k)
        budget = StepBudget(cfg, r, e_total)
        norm = None if norm_all is None else norm_all.to(self.device).view(r, 1, 2)
        held = self._held_out(k, norm)
        live, live_value = self._engine, self._true_target_value(k)

        def act(obs: Tensor) -> Tensor:
            return live.act(obs)

        def value(next_obs: Tensor) -> Tensor:
            return live_value(next_obs)

        def check(done: int) -> None:
            rows = list(budget.active)
            td, actions = _held_out_check(live, held, rows)
            retire(rows, budget.check(done, td, actions))

        def retire(rows: list[int], stopping: list[int]) -> None:
            """Save the members ``stopping`` (of ``rows``, the engine's) and drop them."""
            nonlocal live, live_value
            if not stopping:
                return
            self._store.save(k, live.select([rows.index(m) for m in stopping]), stopping)
            if budget.active:
                live = live.select([rows.index(m) for m in budget.active])
                live_value = self._true_target_value(k, live, budget.active)

        buffer, hook, hook_policies, rngs = setup
        stats_of = torch.zeros(e_total, 3, r, device=self.device)  # every update's statistics
        episodes = self._sampler.episodes(
            rngs, k, act, value, e_total, active=lambda: budget.active
        )
        check(0)
        for e, ep in enumerate(episodes):
            rows = list(budget.active)
            target = ep.target
            if norm is not None:
                part = norm[rows]
                target = (target - part[..., 1:]) / part[..., :1]
            batch = ep.obs, ep.action, target
            if buffer is not None:
                obs, action = ep.obs[:, 0], ep.action[:, 0]
                buffer.add_rows(rows, obs=obs, action=action, target=target[:, 0])
                assert ep.minibatch is not None
                mb = buffer.sample_rows(ep.minibatch, rows)
                batch = mb["obs"], mb["action"], mb["target"]
            weights = budget.lr_weights(e)
            if weights is not None:
                weights = torch.as_tensor(weights, dtype=torch.float32, device=self.device)
            live.set_lr_factor(_lr_factor(cfg, e, e_total) * self._pass_lr_scale, weights)
            stats_of[e][:, rows] = live.update(*batch)
            if progress is not None:
                progress(k, e + 1)
            if hook is not None and (e + 1) % cfg.eval_every == 0:
                self._store.save(k, live, rows)  # the hook's policies view the store
                hook(e + 1, hook_policies)
            retire(rows, budget.finish(e + 1))
            if budget.active and budget.due(e + 1):
                check(e + 1)
        if budget.active:
            self._store.save(k, live, list(budget.active))
        self._store.set_updates(k, torch.as_tensor(budget.updates))
        self._store.mark_trained(k)
        means = np.empty((3, r))
        for m, used in enumerate(budget.updates.tolist()):
            window = max(1, used // 10)
            means[:, m] = stats_of[used - window : used, :, m].mean(dim=0).cpu().double().numpy()
        return StepMetrics.of(k, e_total, start, means, tuple(int(u) for u in budget.updates))

    def _step_setup(self, k: int, e_total: int, eval_hook: EvalHook | None) -> _StepSetup:
        """Step ``k``'s replay buffer (``sampling="replay"``), its evaluation hook with the
        policies it is shown, and every member's random stream."""
        cfg, r = self.config, len(self.members)
        buffer = None
        if cfg.sampling == "replay":
            widths = {"obs": self.ensemble.width, "action": 1, "target": 1}
            buffer = ReplayBuffer(r, min(cfg.buffer_size, e_total), widths, self.device)
        hook = eval_hook
        hook_policies = []
        if hook is not None:
            hook_policies = [self.policy(i, copy=False, critics=False) for i in range(r)]
        rngs = [step_rng(int(m.seed), k, self._second_pass) for m in self.members]
        return buffer, hook, hook_policies, rngs

    def _held_out(self, k: int, norm: Tensor | None) -> Episode:
        """Step ``k``'s held-out batch of every member (:func:`.members.budget_rng`), its
        targets in the critic's units (``norm (R, 1, 2)``, ``target_norm``)."""
        rngs = [budget_rng(int(m.seed), k, self._second_pass) for m in self.members]
        held = self._sampler.transition_batch(
            rngs, k, self.config.budget_probe_size, self._engine.act, self._true_target_value(k)
        )
        if norm is None:
            return held
        return held._replace(target=(held.target - norm[..., 1:]) / norm[..., :1])

    def updates_used(self, k: int) -> list[int] | None:
        """Updates each member used at trained step ``k`` (``None`` without the adaptive
        budget; a checkpoint carries them)."""
        used = self._store.updates(k)
        return None if used is None else [int(u) for u in used.tolist()]

    @property
    def episodes(self) -> int:
        """Episodes per step E of the current pass (``rollout_pass_episodes`` in pass 2)."""
        cfg = self.config
        if self._second_pass and cfg.rollout_pass_episodes > 0:
            return cfg.rollout_pass_episodes
        return cfg.episodes_per_step

    def step_episodes(self, k: int) -> int:
        """Episodes of step ``k`` in the current pass: :attr:`episodes`, or for the pass's
        first step ``K-2`` (trained from the initial weights) ``last_step_episodes`` if set."""
        last = self.config.last_step_episodes
        return last if k == self.horizon - 2 and last > 0 else self.episodes

    def _true_target_value(
        self, k: int, engine: EnsembleUpdate | None = None, members: list[int] | None = None
    ) -> Net:
        """``Q_k+1(s', mu_k+1(s'))`` in true units (step ``k+1``'s affine, ``target_norm``)
        of ``engine``'s target networks (default: the trainer's), which hold ``members``
        (default: all)."""
        eng = self._engine if engine is None else engine
        nxt = self._store.value_affine(k + 1) if k + 1 <= self.horizon - 2 else None
        if nxt is None:
            return eng.target_value
        if members is not None:
            nxt = nxt[members]
        scale, shift = (t.to(self.device).view(-1, 1, 1) for t in nxt.unbind(dim=1))

        def value(next_obs: Tensor) -> Tensor:
            return eng.target_value(next_obs) * scale + shift

        return value


def _joint_leader(
    task: VehicleTask, cfg: FHDDPGConfig, rec: Recording
) -> NDArray[np.float64] | None:
    """The recorded leader inputs ``(K + H, M)`` a member's start box keeps: with
    ``rollout_leader="joint"`` behind a leader with memory (broadcasting ``H`` planned inputs
    or none), else ``None`` (the leader's inputs then drawn fresh,
    :meth:`~v2xplatoon.sim.task.VehicleTask.sample_leader_pair` or ``sample_leader_window``)."""
    if cfg.rollout_leader != "joint":
        return None
    base = task.leader.base if isinstance(task.leader, PreviewLeader) else task.leader
    return rec.leader if has_memory(base) else None


def _held_out_check(
    engine: EnsembleUpdate, held: Episode, members: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Held-out TD errors ``(A,)`` and probe actions ``(A, P)`` [m/s^2] of ``engine``, which
    holds ``members`` (the rows of ``held`` they are checked on)."""
    idx = torch.as_tensor(members, dtype=torch.long, device=held.obs.device)
    obs, action, target = (t.index_select(0, idx) for t in (held.obs, held.action, held.target))
    with torch.inference_mode(), engine.autocast():
        q = engine.critic(obs, action).float()
    td = (q - target).square().mean(dim=(1, 2))
    actions = engine.act(obs)[..., 0]
    return td.cpu().double().numpy(), actions.cpu().double().numpy()


def _lr_factor(config: FHDDPGConfig, episode: int, total: int) -> float:
    """Learning-rate factor of ``episode`` of ``total``: 1, or a cosine decay to 0."""
    if config.lr_schedule == "constant":
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * episode / total))


def _build_engine(ens: Ensemble, cfg: FHDDPGConfig, device: torch.device) -> EnsembleUpdate:
    """Online networks at every member's initial weights, and their optimizers.

    With ``normalize_inputs`` observations are scaled by :func:`input_scale` (padded
    columns by 0) and the critic's action by ``1 / u_max``.
    """
    in_scale = a_scale = None
    if cfg.normalize_inputs:
        scale = np.zeros((len(ens), 1, ens.width))
        for i, m in enumerate(ens.members):
            scale[i, 0, : ens.obs_dims[i]] = input_scale(m.task, cfg.box)
        in_scale = torch.tensor(scale, dtype=torch.float32)
        a_scale = torch.tensor(1.0 / np.abs(ens.bounds).max(axis=1), dtype=torch.float32)
        a_scale = a_scale.view(-1, 1, 1)
    u_max = ens.bounds[:, 1].tolist()
    actor = EnsembleActor(ens.obs_dims, cfg.actor_hidden, u_max, in_scale, device)
    critic = EnsembleCritic(
        ens.obs_dims,
        cfg.critic_hidden,
        in_scale,
        a_scale,
        device,
        cfg.critic_form == "quadratic",
        cfg.critic_activation,
    )
    draw_initial(actor, critic, ens.init_generators())
    compile_now = cfg.compile == "on" or (cfg.compile == "auto" and len(ens) >= COMPILE_MIN_MEMBERS)
    return EnsembleUpdate(
        actor,
        critic,
        cfg.lr_actor,
        cfg.lr_critic,
        bf16=cfg.dtype == "bfloat16",
        compile=compile_now,
        pair_weight=cfg.pair_weight if cfg.paired_actions else 0.0,
        actor_half=cfg.actor_distinct_states,
        critic_half=cfg.critic_distinct_states,
    )
