"""The coordinated step and batched closed-loop roll-outs of a platoon of controllers.

Within step ``k`` the leader's input comes first (:func:`begin_step`), then
followers decide in order 1, 2, ..., N-1 (:func:`fill_inputs`), each observing
its SSDP (:func:`observe`), which may include the step-``k`` inputs of its
predecessors (paper Sec. IV-B); :func:`advance` then moves the whole
:class:`~v2xplatoon.sim.state.SimState` one step. These four functions are the
only step loop of the package: roll-outs, the Gymnasium envs, the trainers'
transition sampling and evaluation all go through them.

An optional input filter (:class:`InputFilter`, e.g. the safety filter of
:mod:`v2xplatoon.control.safety`) caps each follower's input right after its controller
acts, before later followers observe it; the requested-minus-applied inputs are the
filter's interventions (:attr:`Trajectory.interventions`).

A command may watch long roll-outs (:func:`count_steps`, e.g. a progress bar on a
drive cycle); counting never touches the numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import channel, dynamics
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.ssdp import SSDP, history_depth
from v2xplatoon.sim.state import SimState, as_sim_state

__all__ = [
    "Controller",
    "InputFilter",
    "begin_step",
    "with_plan",
    "fill_inputs",
    "cap_input",
    "observe",
    "advance",
    "carry_memory",
    "iterate",
    "rollout",
    "Trajectory",
    "check_controllers",
    "StepCounter",
    "count_steps",
]

Array = NDArray[np.float64]


@runtime_checkable
class Controller(Protocol):
    """A time-indexed, batched policy of one follower on its SSDP's observation."""

    @property
    def ssdp(self) -> SSDP:
        """The state space the controller observes."""
        ...

    def act(self, obs: Array, k: int) -> Array:
        """Control input ``(B,)`` [m/s^2] for observations ``(B, dim)`` at decision ``k``."""
        ...


@runtime_checkable
class InputFilter(Protocol):
    """Caps the followers' inputs from above at each step, whatever their controllers.

    The cap of step ``k`` depends on the state at ``k`` (on-board measurements and the
    V2X fields the state holds), so it is computed once per step for every vehicle; each
    follower then applies ``min(u_controller, cap)``, clipped to the input bounds. A filter
    may also define ``refine(state, k, params, u, j, caps)``, called after vehicle ``j``
    has applied its input, to lower the caps of the vehicles behind it in place, and
    ``remember(state, k, params)``, whose ``(B, N-1)`` array the next state carries as
    ``SimState.safety_memory`` (a filter with memory; :func:`carry_memory`).
    """

    def bounds(
        self, state: SimState, k: int, params: PlatoonParams, leader_u: Array | None = None
    ) -> Array:
        """``(B, N)`` largest input [m/s^2] each vehicle may apply at step ``k`` (column 0,
        the leader, is not used; ``+inf``: no cap). ``leader_u (B,)``: the leader's input of
        step ``k`` (decided before every follower), when known."""
        ...


class StepCounter(Protocol):
    """What :func:`count_steps` opens per roll-out (a ``tqdm`` bar is one)."""

    def update(self, n: int = 1) -> Any:
        """``n`` more steps done."""
        ...

    def close(self) -> Any:
        """The roll-out has ended (or was abandoned)."""
        ...


_open_counter: ContextVar[Callable[[int], StepCounter | None] | None] = ContextVar(
    "open_counter", default=None
)


@contextmanager
def count_steps(open_counter: Callable[[int], StepCounter | None]) -> Iterator[None]:
    """Within the block, every :func:`iterate` (and :func:`rollout`) of ``K`` steps calls
    ``open_counter(K)`` and counts its steps on the counter returned (``None``: not this
    one). For progress only: the roll-outs' numbers are the same with or without it."""
    token = _open_counter.set(open_counter)
    try:
        yield
    finally:
        _open_counter.reset(token)


def begin_step(leader_u: Array, params: PlatoonParams) -> Array:
    """Inputs ``u (B, N)`` at the start of a step: the leader's (clipped, eq44) in column 0,
    zeros where the followers have not decided yet."""
    leader_u = np.asarray(leader_u, dtype=np.float64)
    u = np.zeros((leader_u.shape[0], params.n_vehicles))
    u[:, 0] = dynamics.clip_input(leader_u, params)
    return u


def with_plan(state: SimState, leader_inputs: Array, k: int, preview: int) -> SimState:
    """``state`` carrying the leader's plan of step ``k``: ``leader_inputs[:, k+1 : k+1+H]``
    (``leader_inputs (B, K + H)``, clipped by the leader model, ``H = preview``); ``state``
    itself when ``preview`` is 0. Past the inputs drawn (the observation after the last
    decision, ``k = K``) the plan reads 0, as the predecessors' inputs there do."""
    if not preview:
        return state
    plan = np.zeros((leader_inputs.shape[0], preview))
    ahead = leader_inputs[:, k + 1 : k + 1 + preview]
    plan[:, : ahead.shape[1]] = ahead
    return state._replace(leader_plan=plan)


def observe(state: SimState, u: Array, ssdp: SSDP, vehicle: int) -> Array:
    """Observation ``(B, dim)`` of ``vehicle`` on ``ssdp`` given the inputs decided so far.

    With a channel (``state.channel``) the other vehicles' fields are the messages
    ``vehicle`` holds, ``age`` columns their ages and ``act<h>`` columns the vehicle's own
    input ``h`` steps back, from its log of sent messages (docs/channel.md §4; no channel:
    ``ValueError``). ``plan<h>`` columns read ``state.leader_plan`` (:func:`with_plan`).
    """
    obs = ssdp.observe(state.vehicles, u, vehicle, state.leader_plan)
    n = state.vehicles.acc.shape[1]
    if state.channel is None:
        if history_depth(ssdp, vehicle, n):
            raise ValueError(
                f"ssdp {ssdp.name}: observes its own past inputs, which the V2X channel's log "
                "of sent messages keeps; the state carries no channel (use one, e.g. 'perfect')"
            )
        return obs
    cols = ssdp.columns(vehicle, n)
    if any(q.startswith("plan") for _, q in cols):
        raise ValueError(
            f"ssdp {ssdp.name}: the leader's plan is not carried by the V2X channel model; "
            "observe it without a channel"
        )
    return channel.observe(state.channel, obs, cols, u, vehicle, ssdp.age_max)


def fill_inputs(
    state: SimState,
    u: Array,
    k: int,
    controllers: Mapping[int, Controller],
    vehicles: Sequence[int],
    params: PlatoonParams,
    caps: Array | None = None,
    requested: Array | None = None,
    refine: Callable[..., None] | None = None,
) -> Array:
    """Let ``vehicles`` decide in the given order, writing clipped inputs into ``u`` (in place).

    ``u`` is ``(B, N)`` and must already hold the inputs of earlier deciders. With ``caps``
    (``(B, N)``, :meth:`InputFilter.bounds`) vehicle ``j`` applies
    ``clip(min(u_controller, caps[:, j]))`` and later vehicles observe that; ``requested``
    (``(B, N)``, written in place) then receives the clipped inputs the controllers asked for;
    ``refine(state, k, params, u, j, caps)`` (a filter's optional ``refine`` method) may
    lower later vehicles' caps once vehicle ``j`` has applied its input.
    """
    for j in vehicles:
        ctrl = controllers[j]
        obs = observe(state, u, ctrl.ssdp, j)
        u[:, j] = dynamics.clip_input(np.asarray(ctrl.act(obs, k), dtype=np.float64), params)
        if caps is not None:
            if requested is not None:
                requested[:, j] = u[:, j]
            cap_input(state, u, k, j, params, caps, refine)
    return u


def cap_input(
    state: SimState,
    u: Array,
    k: int,
    j: int,
    params: PlatoonParams,
    caps: Array,
    refine: Callable[..., None] | None = None,
) -> None:
    """Vehicle ``j``'s input ``u[:, j]`` (already clipped) capped by ``caps[:, j]`` and
    clipped again, in place; then ``refine(state, k, params, u, j, caps)`` may lower the
    caps of the vehicles behind it (:func:`fill_inputs`)."""
    u[:, j] = dynamics.clip_input(np.minimum(u[:, j], caps[:, j]), params)
    if refine is not None:
        refine(state, k, params, u, j, caps)


def advance(state: SimState, u: Array, params: PlatoonParams) -> tuple[SimState, Array]:
    """Apply the inputs ``u (B, N)`` of one step: ``(next state, scaled rewards (B, N))`` (eq13)."""
    rewards = dynamics.reward(state.vehicles, u, params)
    vehicles = dynamics.step(state.vehicles, u, params)
    if state.channel is None:
        return SimState(vehicles), rewards
    return SimState(vehicles, channel.end_step(state.channel, u, vehicles)), rewards


def carry_memory(
    safety: InputFilter | None, state: SimState, k: int, nxt: SimState, params: PlatoonParams
) -> SimState:
    """``nxt`` carrying what ``safety`` remembers of ``state``, the state of step ``k``
    (its optional ``remember(state, k, params)``, :class:`InputFilter`); ``nxt`` itself
    for a filter without memory."""
    remember = getattr(safety, "remember", None)
    memory = None if remember is None else remember(state, k, params)
    return nxt if memory is None else nxt._replace(safety_memory=memory)


def check_controllers(
    controllers: Mapping[int, Controller], params: PlatoonParams, skip: Sequence[int] = ()
) -> None:
    """Raise ``ValueError`` unless every follower not in ``skip`` has a valid controller."""
    n = params.n_vehicles
    for j in range(1, n):
        if j in skip:
            continue
        if j not in controllers:
            raise ValueError(f"controllers: follower {j} has no controller (N = {n})")
        controllers[j].ssdp.columns(j, n)  # validates the SSDP for this vehicle


@dataclass(frozen=True)
class Trajectory:
    """A batched rollout. Arrays are time-major: ``(K+1, B, N)`` states, ``(K, B, N)`` inputs."""

    spacing_error: Array
    speed_error: Array
    acc: Array
    position: Array
    velocity: Array
    inputs: Array
    """Applied (clipped) inputs u_j,k [m/s^2], ``(K, B, N)``."""
    rewards: Array
    """Scaled rewards (eq13 x reward_scale), ``(K, B, N)``."""
    min_gap: Array
    """Smallest bumper-to-bumper gap over the episode per follower [m], ``(B, N-1)``."""
    interventions: Array | None = None
    """Requested minus applied input [m/s^2], ``(K, B, N)``, >= 0: how much an input filter
    lowered each controller's (clipped) command; 0 where it did not act; zeros without a
    filter (pass ``None``)."""
    filtered: bool = False
    """Whether an input filter ran (then :meth:`summary` reports its interventions)."""

    def __post_init__(self) -> None:
        if self.interventions is None:
            object.__setattr__(self, "interventions", np.zeros_like(self.inputs))

    def returns(self, vehicle: int) -> Array:
        """Scaled return of ``vehicle`` per episode, ``(B,)`` (the paper's performance)."""
        return self.rewards[:, :, vehicle].sum(axis=0)

    def state_at(self, k: int) -> PlatoonState:
        """The platoon state at step ``k`` with fields ``(B, N)``."""
        return PlatoonState(
            self.spacing_error[k],
            self.speed_error[k],
            self.acc[k],
            self.position[k],
            self.velocity[k],
        )

    @property
    def collided(self) -> NDArray[np.bool_]:
        """``(B, N-1)``: whether the gap of each follower ever reached <= 0."""
        return self.min_gap <= 0.0

    def summary(self, vehicle: int) -> dict[str, Any]:
        """Mean/std performance, safety and spacing-error amplification for ``vehicle``; with
        a filter (``filtered``) also its interventions (:meth:`intervention_summary`)."""
        ret = self.returns(vehicle)
        return {
            "mean": float(ret.mean()),
            "std": float(ret.std(ddof=1)) if ret.size > 1 else 0.0,
            "episodes": int(ret.size),
            "min_gap": float(self.min_gap.min()),
            "collisions": int(self.collided.any(axis=1).sum()),
            "spacing_amplification": self.spacing_amplification().tolist(),
            **(self.intervention_summary(vehicle) if self.filtered else {}),
        }

    def intervention_summary(self, vehicle: int | None = None) -> dict[str, Any]:
        """How often and by how much an input filter lowered the followers' inputs.

        Over the steps of ``vehicle`` (``None``: every follower): ``interventions`` (steps
        where the filter acted), ``intervention_rate`` (their share of the steps),
        ``intervention_mean`` (mean reduction [m/s^2] over the steps it acted, 0 if never)
        and ``intervention_max`` [m/s^2]. All 0 without a filter.
        """
        iv = self.interventions
        assert iv is not None  # zeros when none was given (__post_init__)
        part = iv[:, :, 1:] if vehicle is None else iv[:, :, vehicle]
        acted = part > 0.0
        count = int(acted.sum())
        return {
            "interventions": count,
            "intervention_rate": float(count / part.size) if part.size else 0.0,
            "intervention_mean": float(part[acted].mean()) if count else 0.0,
            "intervention_max": float(part.max()) if part.size else 0.0,
        }

    def spacing_amplification(self) -> Array:
        """``(N-2,)``: mean over episodes of ||e_p,i||_2 / ||e_p,i-1||_2 for i = 2..N-1.

        Values below 1 mean spacing errors shrink along the platoon (string
        stability in the l2 sense on these episodes).
        """
        norms = np.sqrt((self.spacing_error**2).sum(axis=0))  # (B, N)
        if norms.shape[1] < 3:
            return np.zeros(0)
        ratio = norms[:, 2:] / np.maximum(norms[:, 1:-1], 1e-12)
        return ratio.mean(axis=0)


def iterate(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    leader_inputs: Array,
    initial: SimState | PlatoonState | None = None,
    preview: int = 0,
    safety: InputFilter | None = None,
    requested: Callable[[int, Array], Any] | None = None,
) -> Iterator[tuple[int, SimState, Array, Array]]:
    """Yield ``(k, state_k, u_k (B, N), scaled reward_k (B, N))`` for k = 0..K-1, then
    ``(K, state_K, empty, empty)``; the closed loop without recording (for long batches).

    ``leader_inputs`` is ``(B, K + preview)``: with a preview ``H`` its last ``H`` columns
    are the leader's plan beyond the episode, and every state carries the plan of its step.
    ``u_k`` holds the applied inputs; with ``safety`` each follower's input is capped by
    :meth:`InputFilter.bounds` and ``requested(k, r)`` (if given) receives the inputs the
    controllers asked for, ``r (B, N)`` (the leader's column is its applied input).
    """
    leader_inputs = np.asarray(leader_inputs, dtype=np.float64)
    batch, horizon = leader_inputs.shape[0], leader_inputs.shape[1] - preview
    if preview < 0 or horizon < 0:
        raise ValueError(f"preview: needs 0 <= H <= the inputs' {leader_inputs.shape[1]} steps")
    check_controllers(controllers, params)
    state = as_sim_state(dynamics.initial_state(params, batch) if initial is None else initial)
    followers = range(1, params.n_vehicles)
    refine = getattr(safety, "refine", None)  # optional: InputFilter docstring
    opener = _open_counter.get()
    counter = None if opener is None else opener(horizon)
    try:
        for k in range(horizon):
            state = with_plan(state, leader_inputs, k, preview)
            u = begin_step(leader_inputs[:, k], params)
            if safety is None:
                fill_inputs(state, u, k, controllers, followers, params)
            else:
                asked = u.copy()
                caps = safety.bounds(state, k, params, u[:, 0])
                fill_inputs(state, u, k, controllers, followers, params, caps, asked, refine)
                if requested is not None:
                    requested(k, asked)
            nxt, r = advance(state, u, params)
            nxt = carry_memory(safety, state, k, nxt, params)
            if counter is not None:
                counter.update(1)
            yield k, state, u, r
            state = nxt
    finally:
        if counter is not None:
            counter.close()
    yield horizon, state, np.empty((batch, 0)), np.empty((batch, 0))


def rollout(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    leader_inputs: Array,
    initial: SimState | PlatoonState | None = None,
    preview: int = 0,
    safety: InputFilter | None = None,
) -> Trajectory:
    """Simulate and record ``B`` episodes of ``K = leader_inputs.shape[1] - preview`` steps.

    Parameters
    ----------
    params : PlatoonParams
    controllers : mapping follower index -> Controller, for every follower 1..N-1.
    leader_inputs : (B, K + preview) array [m/s^2], the leader's inputs (clipped on use).
    initial : optional start state (fields ``(B, N)``); default the paper's.
    preview : how many planned inputs the leader broadcasts (:func:`iterate`).
    safety : optional input filter (e.g. :func:`v2xplatoon.control.safety.parse_safety`)
        applied to every follower; its interventions are recorded.
    """
    batch, horizon = np.shape(leader_inputs)
    horizon -= preview
    n = params.n_vehicles
    rec = {name: np.empty((horizon + 1, batch, n)) for name in PlatoonState._fields}
    inputs, rewards = np.empty((horizon, batch, n)), np.empty((horizon, batch, n))
    asked = np.empty((horizon, batch, n)) if safety is not None else None
    min_gap = np.full((batch, n - 1), np.inf)

    def record(k: int, r: Array) -> None:
        assert asked is not None
        asked[k] = r

    steps = iterate(params, controllers, leader_inputs, initial, preview, safety, record)
    for k, state, u, r in steps:
        for name, arr in zip(PlatoonState._fields, state.vehicles, strict=True):
            rec[name][k] = arr
        min_gap = np.minimum(min_gap, dynamics.gaps(state.vehicles, params))
        if k < horizon:
            inputs[k], rewards[k] = u, r
    interventions = None if asked is None else np.maximum(asked - inputs, 0.0)
    return Trajectory(
        **rec,
        inputs=inputs,
        rewards=rewards,
        min_gap=min_gap,
        interventions=interventions,
        filtered=safety is not None,
    )
