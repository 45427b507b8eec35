"""One follower's control task inside a platoon: the pure core of the envs and trainers.

A :class:`VehicleTask` fixes the platoon parameters, the controlled follower
``vehicle``, its SSDP, the controllers of every other follower and the leader
input model. Its two pure functions split a coordinated step (paper Sec. IV-B)
around the controlled vehicle's decision:

* :meth:`VehicleTask.observe` - the leader's input is given, predecessors
  ``1..i-1`` decide, and the observation of vehicle ``i`` is formed;
* :meth:`VehicleTask.advance` - vehicle ``i`` applies its action, followers
  ``i+1..N-1`` decide, every vehicle moves one step and ``i``'s reward is returned.

:meth:`VehicleTask.sample_start` sweeps start states uniformly from a box, as
backward induction needs (docs/fhddpg.md §4). Under a V2X channel (``channel``)
every state carries the channel's state too: :meth:`VehicleTask.initial_state`
starts with nothing received, :meth:`VehicleTask.sample_start` draws held
messages, ages and messages in flight consistently with the channel
(docs/channel.md §6).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import channel as chan
from v2xplatoon.sim import dynamics, rollout
from v2xplatoon.sim.channel import ChannelConfig
from v2xplatoon.sim.leader import (
    GaussianLeader,
    LeaderModel,
    PreviewLeader,
    has_memory,
    leader_preview,
    leader_spec,
)
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import (
    Controller,
    InputFilter,
    cap_input,
    check_controllers,
    fill_inputs,
)
from v2xplatoon.sim.ssdp import SSDP, get_ssdp, is_plan
from v2xplatoon.sim.state import SimState

__all__ = ["StartBox", "VehicleTask"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StartBox:
    """Uniform box from which start states are swept (docs/fhddpg.md §4)."""

    spacing_error: tuple[float, float] = (-5.0, 5.0)
    """Range of e_p [m] for every follower."""
    speed_error: tuple[float, float] = (-3.0, 3.0)
    """Range of e_v [m/s] for every follower."""
    acc: tuple[float, float] | None = None
    """Range of the controlled vehicle's acc [m/s^2]; ``None`` = ``[acc_min, acc_max]``."""
    other_acc: tuple[float, float] | None = None
    """Range of every other vehicle's acc [m/s^2]; ``None`` = the same as ``acc``. A range
    close to what the other vehicles reach on test episodes concentrates the sweep there."""

    def __post_init__(self) -> None:
        for name in ("spacing_error", "speed_error", "acc", "other_acc"):
            lo_hi = getattr(self, name)
            if lo_hi is not None and not (len(lo_hi) == 2 and lo_hi[0] <= lo_hi[1]):
                raise ValueError(f"box.{name}: needs [low, high] with low <= high, got {lo_hi}")

    def own_acc(self, params: PlatoonParams) -> tuple[float, float]:
        """The controlled vehicle's acc range [m/s^2] under ``params``."""
        return self.acc if self.acc is not None else (params.acc_min, params.acc_max)

    def others_acc(self, params: PlatoonParams) -> tuple[float, float]:
        """Every other vehicle's acc range [m/s^2] under ``params``."""
        return self.other_acc if self.other_acc is not None else self.own_acc(params)


@dataclass(frozen=True)
class VehicleTask:
    """Follower ``vehicle`` learning on ``ssdp`` while the other followers run ``controllers``."""

    params: PlatoonParams
    vehicle: int
    ssdp: SSDP
    controllers: Mapping[int, Controller] = field(default_factory=dict)
    """Controllers of every follower other than ``vehicle``."""
    leader: LeaderModel = field(default_factory=GaussianLeader)
    channel: ChannelConfig | None = None
    """The V2X channel every vehicle's V2X fields go through; ``None``: none (docs/channel.md)."""
    safety: InputFilter | None = None
    """The input filter every follower's input goes through at every step, the controlled
    vehicle's included (e.g. :class:`~v2xplatoon.control.safety.SafetyFilter`): part of the
    environment, in training and in evaluation (docs/safety.md §8); ``None``: none."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "ssdp", get_ssdp(self.ssdp))
        self.ssdp.columns(self.vehicle, self.params.n_vehicles)  # validates vehicle and SSDP
        check_controllers(self.controllers, self.params, skip=(self.vehicle,))
        n, have = self.params.n_vehicles, self.preview
        observers = [(self.vehicle, self.ssdp), *((j, c.ssdp) for j, c in self.controllers.items())]
        for j, s in observers:
            ahead = max((int(q[4:]) for _, q in s.columns(j, n) if is_plan(q)), default=0)
            if ahead > have:
                raise ValueError(
                    f"ssdp {s.name}: vehicle {j} observes the leader's plan {ahead} steps "
                    f"ahead, but the leader broadcasts {have} (leader '.../preview:{ahead}')"
                )
        if self.channel is None and chan.channel_history(n, observers):
            raise ValueError(
                "channel: an SSDP observes a vehicle's own past inputs (act<h>), which the "
                "V2X channel's log of sent messages keeps; give the task a channel "
                "(e.g. 'perfect' or 'delay=3')"
            )

    @property
    def preview(self) -> int:
        """How many planned inputs the leader broadcasts (:func:`~.leader.leader_preview`)."""
        return leader_preview(self.leader)

    @property
    def channel_links(self) -> tuple[int, ...]:
        """Links ``sender * N + receiver`` the vehicles' SSDPs read
        (:func:`~.channel.channel_links`)."""
        observers = {**dict(self.controllers), self.vehicle: self.ssdp}
        return chan.channel_links(self.params.n_vehicles, observers)

    @property
    def channel_history(self) -> int:
        """Own past inputs the vehicles' SSDPs read (:func:`~.channel.channel_history`)."""
        observers = {**dict(self.controllers), self.vehicle: self.ssdp}
        return chan.channel_history(self.params.n_vehicles, observers)

    @property
    def obs_dim(self) -> int:
        """Observation dimension of the controlled vehicle."""
        return self.ssdp.dim(self.vehicle, self.params.n_vehicles)

    def observe(self, state: SimState, leader_u: Array, k: int) -> tuple[Array, Array]:
        """Predecessors decide at step ``k``; returns ``(u (B, N), obs (B, dim))``.

        ``leader_u`` is ``(B,)``; columns ``> i - 1`` of ``u`` are still 0.
        """
        if self.channel is not None and state.channel is None:
            raise ValueError(
                "state: the task has a V2X channel but the state carries none; build start "
                "states with VehicleTask.initial_state / sample_start / with_channel"
            )
        u = rollout.begin_step(leader_u, self.params)
        caps, refine = self._caps(state, u, k, 0)
        fill_inputs(
            state, u, k, self.controllers, range(1, self.vehicle), self.params, caps, refine=refine
        )
        return u, rollout.observe(state, u, self.ssdp, self.vehicle)

    def advance(
        self, state: SimState, u: Array, action: Array, k: int
    ) -> tuple[SimState, Array, Array]:
        """Apply ``action (B,)`` for vehicle ``i``, let the rest decide, step once.

        Returns ``(next_state, reward (B,) scaled, u (B, N) applied)``.
        """
        u, i, p = u.copy(), self.vehicle, self.params
        u[:, i] = dynamics.clip_input(np.asarray(action, dtype=np.float64), p)
        caps, refine = self._caps(state, u, k, i)
        if caps is not None:  # the controlled vehicle's input goes through the filter too
            cap_input(state, u, k, i, p, caps, refine)
        followers = range(i + 1, p.n_vehicles)
        fill_inputs(state, u, k, self.controllers, followers, p, caps, refine=refine)
        nxt, rewards = rollout.advance(state, u, p)
        return rollout.carry_memory(self.safety, state, k, nxt, p), rewards[:, i], u

    def _caps(
        self, state: SimState, u: Array, k: int, decided: int
    ) -> tuple[Array | None, Callable[..., None] | None]:
        """The filter's caps ``(B, N)`` at step ``k`` and its ``refine`` (both ``None``
        without a filter), with the refinements of vehicles ``1..decided-1``, whose inputs
        ``u`` already holds, replayed: the caps a roll-out's step loop reaches when vehicle
        ``decided`` is next (:func:`~.rollout.iterate`)."""
        if self.safety is None:
            return None, None
        caps = self.safety.bounds(state, k, self.params, u[:, 0])
        refine = getattr(self.safety, "refine", None)
        if refine is not None:
            for j in range(1, decided):
                refine(state, k, self.params, u, j, caps)
        return caps, refine

    def initial_state(
        self, batch: int, rng: np.random.Generator | None = None, seed: int | None = None
    ) -> SimState:
        """The paper's start state (docs/model.md §10), repeated over ``batch`` episodes.

        Under a channel nothing is received yet (docs/channel.md §4); its episode keys
        are those of test set ``seed`` (:func:`~.channel.test_keys`, as in an evaluation),
        else drawn from ``rng``, else those of test set 0. Without a channel ``rng`` and
        ``seed`` are unused.
        """
        vehicles = dynamics.initial_state(self.params, batch)
        if self.channel is None:
            return SimState(vehicles)
        if seed is not None or rng is None:
            keys = chan.test_keys(0 if seed is None else seed, batch)
        else:
            keys = chan.channel_keys(rng, batch)
        links, history = self.channel_links, self.channel_history
        ch = chan.init_channel(self.channel, vehicles, keys, rng, links=links, history=history)
        return SimState(vehicles, ch)

    def with_channel(
        self, state: SimState, rng: np.random.Generator, box: StartBox | None = None
    ) -> SimState:
        """``state`` with a channel state drawn consistently with ``self.channel`` (unchanged
        without a channel). A perfect, non-randomised channel draws nothing from ``rng``;
        otherwise (and where an SSDP reads its own past inputs, whose log is then swept over
        the input range) :func:`~.channel.stationary_state` sweeps the messages over ``box``."""
        if self.channel is None:
            return state
        cfg, history = self.channel, self.channel_history
        if cfg.draws_nothing and not history:
            ch = chan.perfect_state(cfg, state.vehicles, self.channel_links)
            return SimState(state.vehicles, ch)
        box = box if box is not None else StartBox()
        p, n = self.params, self.params.n_vehicles
        acc = box.others_acc(p)
        lo = np.array([[box.spacing_error[0]] * n, [box.speed_error[0]] * n, [acc[0]] * n])
        hi = np.array([[box.spacing_error[1]] * n, [box.speed_error[1]] * n, [acc[1]] * n])
        sweep, u_range = (lo, hi), (p.u_min, p.u_max)
        ch = chan.stationary_state(
            cfg, state.vehicles, rng, sweep, u_range, self.ssdp.age_max, self.channel_links, history
        )
        return SimState(state.vehicles, ch)

    def sample_start(self, rng: np.random.Generator, batch: int, box: StartBox) -> SimState:
        """``batch`` start states with every vehicle's errors and acc uniform in ``box``."""
        n = self.params.n_vehicles
        own, other = box.own_acc(self.params), box.others_acc(self.params)
        e_p = rng.uniform(*box.spacing_error, size=(batch, n))
        e_v = rng.uniform(*box.speed_error, size=(batch, n))
        lo, hi = np.full(n, float(other[0])), np.full(n, float(other[1]))
        lo[self.vehicle], hi[self.vehicle] = own
        acc = rng.uniform(lo, hi, size=(batch, n))
        state = SimState(dynamics.state_from_errors(e_p, e_v, acc, self.params))
        return self.with_channel(state, rng, box)

    def sample_leader(self, rng: np.random.Generator, batch: int) -> Array:
        """``(batch,)`` leader inputs for one step from the leader model.

        Refused for a leader with memory or a preview: its next input depends on its state,
        which a swept start state does not carry yet (docs/leaders.md §6).
        """
        if has_memory(self.leader) or isinstance(self.leader, PreviewLeader):
            raise ValueError(
                f"leader {leader_spec(self.leader)}: has memory or a preview; draw a step's "
                "input with the next one (sample_leader_pair, docs/leaders.md §6)"
            )
        return self.leader.sample(rng, batch, 1)[:, 0]

    def sample_leader_pair(self, rng: np.random.Generator, batch: int) -> tuple[Array, Array]:
        """``(u_0,k, u_0,k+1)``, each ``(batch,)``: a swept step's leader input and the next.

        A leader with memory draws them as one two-step window of its stationary law (every
        model's episode starts in it), so the next input follows the current one as in an
        episode; an i.i.d. leader draws them apart, as it always has (the same bytes). A
        leader broadcasting a plan is refused here: its steps draw the plans with the inputs
        (:meth:`sample_leader_window`, docs/leaders.md §6).
        """
        if isinstance(self.leader, PreviewLeader):
            raise ValueError(
                f"leader {leader_spec(self.leader)}: broadcasts a plan; draw a step's inputs "
                "with the plans (sample_leader_window, docs/leaders.md §6)"
            )
        if has_memory(self.leader):
            window = self.leader.sample(rng, batch, 2)
            return window[:, 0], window[:, 1]
        return self.sample_leader(rng, batch), self.sample_leader(rng, batch)

    def sample_leader_window(self, rng: np.random.Generator, batch: int) -> Array:
        """``(batch, H + 2)`` inputs ``u_0,k .. u_0,k+H+1`` of a leader broadcasting ``H``
        planned inputs (``.../preview:H``): one window of its base model's stationary law.

        A swept step's leader input is column 0, its plan columns ``1..H``; the next step's
        input is column 1, its plan columns ``2..H+1`` (:func:`~.rollout.with_plan`'s
        convention). Only for a leader with a preview (:attr:`preview` >= 1).
        """
        if not isinstance(self.leader, PreviewLeader):
            raise ValueError(
                f"leader {leader_spec(self.leader)}: broadcasts no plan; draw a step's inputs "
                "with sample_leader_pair"
            )
        return self.leader.base.sample(rng, batch, self.preview + 2)
