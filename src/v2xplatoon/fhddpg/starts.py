"""Start states from roll-outs: pass 2 of ``start_states="rollout"``, and the other
vehicles' states with ``rollout_others="joint"`` (docs/fhddpg.md §14).

Pass 1 sweeps the fixed box of docs/fhddpg.md §4. Each member then rolls out its
own pass-1 policy from the paper's initial state, with leader inputs drawn from
the training leader model (the member's own stream, never the test seed), and
records every vehicle's ``e_p``, ``e_v`` and ``acc`` at steps ``0 .. K-1``.
Pooled over steps and roll-outs, their per-column mean and std give pass 2's
box: uniform in ``mean +- widen * sqrt(3) * std`` (``widen = 1``: a uniform box
with the recorded std). The controlled vehicle's acc stays uniform over the
training box's range, so the consequences of every action are still explored;
the other vehicles' acc are clipped to ``[acc_min, acc_max]``. A fraction ``mix`` of
the start states still comes from pass 1's box: the roll-outs' box misses the paper's
initial errors (a test episode's first steps) and every state a policy drifts to
from there, and without such states a policy has never learnt to recover from them.
With ``others="joint"`` the other vehicles' states are not drawn column by column but
copied together from one recorded roll-out at the same step, so the quantities an SSDP
does not observe keep their relation to those it does (on a real trajectory a
predecessor's acc follows its errors; in a box they are independent). Pass 1 then
copies them from roll-outs recorded before it with the controlled vehicle at ``u = 0``
(:class:`ZeroPolicy`; nothing is trained yet, and the vehicles ahead do not depend on it).
Under a lossy or delayed V2X channel the roll-outs also record the channel's state, and
a start state copied from roll-out ``m`` at step ``k`` takes its channel state from the
same roll-out and step: which messages each receiver holds, their ages, the messages in
flight and the loss chain. Their ``e_p, e_v, acc`` are the roll-out's (widened) states at
the steps they were sent, the current step's messages carry the start state itself, and
the episode key is drawn afresh (:func:`resume_channel`).
Only the simulator and the member's own policy are used: the learner stays model-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import channel as chan
from v2xplatoon.sim import dynamics, rollout
from v2xplatoon.sim.channel import ChannelState
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP, history_depth, is_input
from v2xplatoon.sim.state import SimState, map_arrays
from v2xplatoon.sim.task import StartBox, VehicleTask

__all__ = [
    "RolloutBox",
    "ZeroPolicy",
    "UniformPolicy",
    "record_states",
    "record_rollouts",
    "Recording",
    "resume_channel",
    "RecordedChannel",
    "MessageHistory",
    "box_ranges",
    "obs_bounds",
    "widen_about_step_mean",
]

Array = NDArray[np.float64]


class RecordedChannel(NamedTuple):
    """The channel side of recorded roll-outs (:func:`record_rollouts`)."""

    states: ChannelState
    """The channel's state at steps ``0..K-1``, leaves ``(K, M, ...)`` (step, roll-out)."""
    inputs: Array
    """``(K, M, N)`` every vehicle's input ``u`` [m/s^2] at those steps."""

    def widened(self, widen: float) -> RecordedChannel:
        """With the inputs' deviations from each step's mean scaled by ``widen``
        (:func:`widen_about_step_mean`), as the copied states are."""
        return self._replace(inputs=widen_about_step_mean(self.inputs[None], widen)[0])


@dataclass(frozen=True)
class RolloutBox:
    """Uniform start-state box per vehicle, rows ``e_p`` [m], ``e_v`` [m/s], ``acc`` [m/s^2]."""

    centre: Array
    """``(3, N)`` centre of each quantity and vehicle, or ``(K, 3, N)`` one per step."""
    half_width: Array
    """Half-width (>= 0), shaped as ``centre``."""
    mix: float = 0.0
    """Fraction of the start states drawn from pass 1's box instead, in [0, 1]."""
    others: Array | None = None
    """``(3, K, M, N)`` recorded states: where given, the other vehicles' ``e_p``, ``e_v``,
    ``acc`` of a step-``k`` start state are copied together from one of the ``M`` recorded
    roll-outs at step ``k`` (``rollout_others="joint"``) instead of drawn from the box."""
    channels: RecordedChannel | None = None
    """The recorded roll-outs' channel states and inputs (widened as :attr:`others`); where
    given with :attr:`others`, a start state's channel state is the one of its roll-out and
    step (:func:`resume_channel`) instead of :meth:`VehicleTask.with_channel`'s sweep."""
    leader: Array | None = None
    """``(K + H, M)`` the recorded roll-outs' leader inputs [m/s^2] (``H``: the planned
    inputs a leader broadcasts, 0 without a preview); where given with :attr:`others`, a
    step-``k`` start state's leader inputs ``u_0,k``, ``u_0,k+1`` (and the plans) are its
    roll-out's (:meth:`sample_with_leader`; ``rollout_leader="joint"``)."""
    sweep_own_log: bool = False
    """Where the channel is resumed from a roll-out: sweep the controlled vehicle's log of
    its own past inputs uniformly over the input range (``rollout_own_log="box"``)."""
    _messages: dict[tuple[float, float], Array] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    """:meth:`MessageHistory.table_of` the recorded roll-outs, per acc range (built once)."""

    @classmethod
    def of(
        cls,
        recorded: Array,
        widen: float,
        mix: float = 0.0,
        centre: str = "pooled",
        others: str = "box",
        others_widen: float = 1.0,
        channels: RecordedChannel | None = None,
        leader: Array | None = None,
        sweep_own_log: bool = False,
    ) -> RolloutBox:
        """The box of recorded states ``(3, K, M, N)`` (and their ``channels`` and ``leader``
        inputs ``(K, M)``, kept with ``others="joint"``; ``sweep_own_log``:
        :attr:`sweep_own_log`).

        ``centre="pooled"``: one box, mean and std pooled over steps and roll-outs.
        ``"step"``: one box per step ``k``, centred on the roll-outs' mean at step ``k``,
        half-width ``widen * sqrt(3) * max(std at k, pooled std)`` (the pooled spread is a
        floor: a step's own spread is zero where every roll-out starts alike).
        ``others="joint"`` keeps ``recorded`` for the other vehicles' states (:attr:`others`),
        their deviations from each step's mean scaled by ``others_widen``
        (:func:`widen_about_step_mean`).
        """
        joint, ch = _copied(recorded, channels, others_widen) if others == "joint" else (None, None)
        lead = leader if others == "joint" else None
        pooled = recorded.std(axis=(1, 2))
        if centre == "pooled":
            half = widen * math.sqrt(3.0) * pooled
            return cls(recorded.mean(axis=(1, 2)), half, mix, joint, ch, lead, sweep_own_log)
        mean_k = recorded.mean(axis=2).transpose(1, 0, 2)  # (K, 3, N)
        std_k = np.maximum(recorded.std(axis=2).transpose(1, 0, 2), pooled)
        half_k = widen * math.sqrt(3.0) * std_k
        return cls(mean_k, half_k, mix, joint, ch, lead, sweep_own_log)

    @classmethod
    def of_ranges(
        cls,
        ranges: Array,
        others: Array | None = None,
        others_widen: float = 1.0,
        channels: RecordedChannel | None = None,
        leader: Array | None = None,
        sweep_own_log: bool = False,
    ) -> RolloutBox:
        """The box ``[lo, hi]`` of ``ranges (3, N, 2)`` (pass 1's, :func:`box_ranges`), the
        other vehicles (and their ``channels`` and ``leader`` inputs) from the recorded states
        ``others`` where given, widened as in :meth:`of`."""
        joint, ch = (None, None) if others is None else _copied(others, channels, others_widen)
        lead = None if others is None else leader
        return cls(*_centre_half(ranges), 0.0, joint, ch, lead, sweep_own_log)

    def sample(
        self, task: VehicleTask, rng: np.random.Generator, batch: int, box: StartBox, k: int = 0
    ) -> SimState:
        """``batch`` start states of step ``k``; the controlled acc uniform over ``box.acc``.

        With ``mix > 0`` each row comes from pass 1's ``box`` with probability ``mix``
        (both candidates are drawn for every row, then one is picked: a fixed number of
        draws per call; with :attr:`others` only the controlled vehicle's columns).
        """
        return self._sample(task, rng, batch, box, k)[0]

    def sample_with_leader(
        self,
        task: VehicleTask,
        rng: np.random.Generator,
        batch: int,
        box: StartBox,
        k: int,
        width: int = 2,
    ) -> tuple[SimState, Array]:
        """``(start states, u_0,k .. u_0,k+width-1 (B, width))``: :meth:`sample`'s start
        states of step ``k < K - 1`` and the leader inputs of the roll-out each one's other
        vehicles are copied from (needs :attr:`leader` and :attr:`others`). ``width = 2``:
        the step's input and the next; ``H + 2`` behind a leader broadcasting ``H`` planned
        inputs (the window :meth:`~v2xplatoon.sim.task.VehicleTask.sample_leader_window`
        draws fresh)."""
        if self.leader is None or self.others is None:
            raise ValueError("RolloutBox: no recorded leader inputs (rollout_leader='joint')")
        if k + width > self.leader.shape[0]:
            raise ValueError(
                f"RolloutBox: step {k} needs leader inputs to {k + width - 1}, the roll-outs "
                f"recorded {self.leader.shape[0]}"
            )
        state, rows = self._sample(task, rng, batch, box, k)
        assert rows is not None
        return state, self.leader[k : k + width, rows].T

    def _sample(
        self, task: VehicleTask, rng: np.random.Generator, batch: int, box: StartBox, k: int
    ) -> tuple[SimState, NDArray[np.int64] | None]:
        """:meth:`sample` and each row's roll-out (``None`` without :attr:`others`)."""
        state, rows = self._sample_box(task, rng, batch, box, k)
        if self.mix <= 0.0:
            return state, rows
        if self.others is None:
            wide, wrows = task.sample_start(rng, batch, box), None
        else:  # pass 1's box for the controlled vehicle, the others still from the roll-outs
            at = _centre_half(box_ranges(task, box))
            wide, wrows = self._sample_box(task, rng, batch, box, k, at)
        pick = rng.random(batch) < self.mix

        def choose(a: Array, b: Array) -> Array:
            return np.asarray(np.where(_rows(pick, a.ndim), b, a), dtype=a.dtype)

        picked = None if rows is None or wrows is None else np.where(pick, wrows, rows)
        return map_arrays(choose, state, wide), picked

    def at(self, k: int) -> tuple[Array, Array]:
        """``(centre, half_width)``, each ``(3, N)``, of step ``k``'s box."""
        if self.centre.ndim == 2:
            return self.centre, self.half_width
        return self.centre[k], self.half_width[k]

    def ranges(self, task: VehicleTask, box: StartBox, k: int) -> Array:
        """``(3, N, 2)`` the ``[lo, hi]`` each start quantity of step ``k`` is drawn from (the
        union with pass 1's box where ``mix > 0``)."""
        p = task.params
        centre, half = self.at(k)
        out = np.stack([centre - half, centre + half], axis=-1)
        if self.others is not None:  # the others span what the roll-outs recorded at step k
            rec = self.others[:, k]  # (3, M, N)
            rest = np.arange(p.n_vehicles) != task.vehicle
            out[:, rest] = np.stack([rec.min(axis=1), rec.max(axis=1)], axis=-1)[:, rest]
        out[2] = np.clip(out[2], p.acc_min, p.acc_max)
        out[2, task.vehicle] = box.own_acc(p)
        if self.mix > 0.0:  # with others, the mixture's rows copy them from the roll-outs too
            wide = box_ranges(task, box)
            cols = slice(None) if self.others is None else [task.vehicle]
            out[:, cols, 0] = np.minimum(out[:, cols, 0], wide[:, cols, 0])
            out[:, cols, 1] = np.maximum(out[:, cols, 1], wide[:, cols, 1])
        return out

    def _sample_box(
        self,
        task: VehicleTask,
        rng: np.random.Generator,
        batch: int,
        box: StartBox,
        k: int,
        at: tuple[Array, Array] | None = None,
    ) -> tuple[SimState, NDArray[np.int64] | None]:
        """``batch`` start states of step ``k`` from the box ``at = (centre, half_width)``
        (default: this box's at ``k``), the other vehicles as :meth:`sample` says; and each
        row's roll-out (``None`` without :attr:`others`)."""
        p = task.params
        centre, half = self.at(k) if at is None else at
        e_p, e_v, acc = (
            rng.uniform(c - h, c + h, size=(batch, c.shape[0]))
            for c, h in zip(centre, half, strict=True)
        )
        acc[:, task.vehicle] = rng.uniform(*box.own_acc(p), size=batch)
        if self.others is None:
            acc = np.clip(acc, p.acc_min, p.acc_max)
            state = SimState(dynamics.state_from_errors(e_p, e_v, acc, p))
            return task.with_channel(state, rng, box), None  # messages drawn as in the sweep
        rows = rng.integers(self.others.shape[2], size=batch)  # one recorded roll-out per row
        rec = self.others[:, k, rows]  # the others' states of that roll-out at step k
        rest = np.arange(p.n_vehicles) != task.vehicle
        for arr, r in zip((e_p, e_v, acc), rec, strict=True):
            arr[:, rest] = r[:, rest]
        acc = np.clip(acc, p.acc_min, p.acc_max)
        state = SimState(dynamics.state_from_errors(e_p, e_v, acc, p))
        cfg = task.channel
        if self.channels is None or cfg is None or cfg.draws_nothing:
            return task.with_channel(state, rng, box), rows
        recorded = map_arrays(lambda a: np.take(a[k], rows, axis=0), self.channels.states)
        current = np.stack([e_p, e_v, acc])
        bounds = (p.acc_min, p.acc_max)
        if bounds not in self._messages:
            self._messages[bounds] = MessageHistory.table_of(
                self.others, self.channels.inputs, bounds
            )
        past = MessageHistory(self._messages[bounds], rows, current)
        ch = resume_channel(recorded, past, chan.channel_keys(rng, batch))
        depth = history_depth(task.ssdp, task.vehicle, p.n_vehicles) if self.sweep_own_log else 0
        if depth:  # the own inputs drawn as the own state is, from the box
            sent = ch.sent.copy()
            sent[:, 1 : depth + 1, task.vehicle, 3] = rng.uniform(
                p.u_min, p.u_max, size=(batch, depth)
            )
            ch = ch._replace(sent=sent)
        return SimState(state.vehicles, ch), rows


@dataclass(frozen=True)
class MessageHistory:
    """The history of the start states' roll-outs: the messages ``table (K, M, N, 4)``
    (:meth:`table_of`) recorded before the start step, and the start states ``current
    (3, B, N)`` at it (``rows (B,)``: each start state's roll-out)."""

    table: Array
    rows: NDArray[np.int64]
    current: Array

    @staticmethod
    def table_of(states: Array, inputs: Array, acc_range: tuple[float, float]) -> Array:
        """``(K, M, N, 4)`` every recorded message ``[e_p, e_v, acc, u]`` by step, roll-out
        and sender, from the states ``(3, K, M, N)`` (acc clipped to ``acc_range``) and the
        inputs ``(K, M, N)``."""
        table = np.empty((*inputs.shape, 4))
        table[..., :3] = np.moveaxis(states, 0, -1)
        table[..., 2] = np.clip(table[..., 2], *acc_range)
        table[..., 3] = inputs
        return table

    def message(self, step: NDArray[np.int64], vehicle: NDArray[np.int64], k: int) -> Array:
        """``(..., 4)`` the message ``[e_p, e_v, acc, u]`` that ``vehicle`` sent at ``step``
        (both ``(B, ...)``, ``0 <= step <= k``; the start step's ``u`` is not decided yet: 0)."""
        shape = (-1, *([1] * (step.ndim - 1)))
        _, m, n, _ = self.table.shape
        now = step == k
        # flat row indices and np.take: the same elements as fancy indexing, ~3x faster
        own = (np.arange(step.shape[0]).reshape(shape) * n + vehicle) if now.any() else None
        if own is not None and now.all():  # e.g. the messages of the start step itself
            return np.take(self.own, own, axis=0)
        at = (np.minimum(step, k - 1).clip(0) * m + self.rows.reshape(shape)) * n + vehicle
        old = np.take(self.table.reshape(-1, 4), at, axis=0)
        if own is None:
            return old
        return np.where(now[..., None], np.take(self.own, own, axis=0), old)

    @cached_property
    def own(self) -> Array:
        """``(B * N, 4)`` the start states' own messages (``u = 0``; built once), row
        ``b * N + i`` for start state ``b`` and sender ``i``."""
        out = np.zeros((*self.current.shape[1:], 4))
        out[..., :3] = np.moveaxis(self.current, 0, -1)
        return out.reshape(-1, 4)


def resume_channel(
    recorded: ChannelState, past: MessageHistory, keys: NDArray[np.uint64]
) -> ChannelState:
    """A channel state recorded at step ``k`` of ``B`` roll-outs, resumed at start states.

    Every held and in-flight message is ``past``'s message of the step it was sent (a
    roll-out's channel starts at clock 0, so a stamp is a step; the start step's carry the
    start states themselves), and the episode ``keys (B,)`` replace the recorded ones (fresh
    draws from step ``k`` on); which messages are held, in flight or lost is the recording's.
    """
    k = int(recorded.clock[0])
    batch, n = recorded.held.shape[0], recorded.n_vehicles
    senders = np.broadcast_to(recorded.link[:1] // n, recorded.stamp.shape).astype(np.int64)
    got = recorded.stamp >= 0
    msg = past.message(np.where(got, recorded.stamp, 0), senders, k)
    held = np.where(got[..., None], msg, recorded.held)  # nothing received yet: as recorded
    sent = recorded.sent.copy()
    every = np.broadcast_to(np.arange(n), (batch, n))
    for lag in range(min(sent.shape[1], k + 1)):
        sent[:, lag] = past.message(np.full((batch, n), k - lag), every, k)
    return recorded._replace(key=np.asarray(keys, dtype=np.uint64), held=held, sent=sent)


def _copied(
    recorded: Array, channels: RecordedChannel | None, widen: float
) -> tuple[Array, RecordedChannel | None]:
    """The recorded states ``(3, K, M, N)`` and their channels as copied into start states:
    both widened about each step's mean by ``widen``."""
    ch = None if channels is None else channels.widened(widen)
    return widen_about_step_mean(recorded, widen), ch


def _centre_half(ranges: Array) -> tuple[Array, Array]:
    """``(centre, half_width)`` of ``ranges (..., 2)``."""
    lo, hi = ranges[..., 0], ranges[..., 1]
    return (lo + hi) / 2.0, (hi - lo) / 2.0


def box_ranges(task: VehicleTask, box: StartBox) -> Array:
    """``(3, N, 2)`` the ``[lo, hi]`` of ``e_p``, ``e_v``, ``acc`` per vehicle in
    :meth:`VehicleTask.sample_start`'s box sweep."""
    p = task.params
    out = np.empty((3, p.n_vehicles, 2))
    out[0], out[1], out[2] = box.spacing_error, box.speed_error, box.others_acc(p)
    out[2, task.vehicle] = box.own_acc(p)
    return out


_ROW = {"e_p": 0, "e_v": 1, "acc": 2}


def obs_bounds(task: VehicleTask, ranges: Array) -> tuple[Array, Array]:
    """``(lo, hi)``, each ``(dim,)``: the range of each observation column given the start
    quantities' ``ranges (3, N, 2)``; inputs ``u`` and the leader's plan span
    ``[u_min, u_max]``, ages ``[0, age_max]``."""
    p = task.params
    cols = task.ssdp.columns(task.vehicle, p.n_vehicles)
    lo, hi = np.empty(len(cols)), np.empty(len(cols))
    for c, (j, q) in enumerate(cols):
        if q in _ROW:
            lo[c], hi[c] = ranges[_ROW[q], j]
        elif is_input(q):
            lo[c], hi[c] = p.u_min, p.u_max
        else:  # age [steps]
            lo[c], hi[c] = 0.0, float(task.ssdp.age_max)
    return lo, hi


@dataclass(frozen=True)
class ZeroPolicy:
    """``u = 0`` at every step: drives the controlled vehicle in the roll-outs recorded
    before pass 1, when no policy is trained yet (the vehicles ahead of it do not depend on
    it; the followers behind see it coast)."""

    ssdp: SSDP

    def act(self, obs: Array, k: int) -> Array:
        """Zeros ``(B,)`` [m/s^2] for observations ``(B, dim)``."""
        return np.zeros(obs.shape[0])


@dataclass(frozen=True)
class UniformPolicy:
    """``u`` uniform over ``[u_min, u_max]`` at every step and row, from ``rng``: drives the
    controlled vehicle in the roll-outs recorded before pass 1 with
    ``rollout_prepass="uniform"`` (the behaviour actions of ``exploration="uniform"``)."""

    ssdp: SSDP
    bounds: tuple[float, float]
    """``(u_min, u_max)`` [m/s^2]."""
    rng: np.random.Generator

    def act(self, obs: Array, k: int) -> Array:
        """``(B,)`` uniform inputs [m/s^2] for observations ``(B, dim)``."""
        return np.asarray(self.rng.uniform(*self.bounds, size=obs.shape[0]), dtype=np.float64)


def widen_about_step_mean(recorded: Array, widen: float) -> Array:
    """Recorded states ``(3, K, M, N)`` with every roll-out's deviation from the step's mean
    (over the ``M`` roll-outs) scaled by ``widen``: the whole joint state of the other
    vehicles moves together, so linear relations between its columns are kept while each
    spreads ``widen`` times as far (``widen = 1``: ``recorded`` itself)."""
    if widen == 1.0:
        return recorded
    mean = recorded.mean(axis=2, keepdims=True)
    return mean + widen * (recorded - mean)


def _rows(pick: NDArray[np.bool_], ndim: int) -> NDArray[np.bool_]:
    """``pick (B,)`` shaped to broadcast against a leaf ``(B, ...)`` of ``ndim`` axes."""
    return pick.reshape(-1, *([1] * (ndim - 1)))


def record_states(
    task: VehicleTask, policy: Controller, rng: np.random.Generator, episodes: int
) -> Array:
    """``(3, K, M, N)`` ``e_p``, ``e_v``, ``acc`` of ``M = episodes`` roll-outs of ``policy``
    (:func:`record_rollouts` without the channel states)."""
    return record_rollouts(task, policy, rng, episodes)[0]


class Recording(NamedTuple):
    """Recorded roll-outs (:func:`record_rollouts`)."""

    states: Array
    """``(3, K, M, N)``: ``e_p``, ``e_v``, ``acc`` at steps ``0..K-1``."""
    channels: RecordedChannel | None
    """The channel's state and every vehicle's input at those steps (``None`` without a
    channel)."""
    leader: Array
    """``(K + H, M)`` the leader's (clipped) inputs at those steps [m/s^2] and, behind a
    leader broadcasting ``H`` planned inputs, the ``H`` it planned past the last."""


def record_rollouts(
    task: VehicleTask, policy: Controller, rng: np.random.Generator, episodes: int
) -> Recording:
    """``M = episodes`` roll-outs of ``policy`` (:class:`Recording`).

    ``policy`` drives ``task``'s vehicle, the task's controllers the other followers;
    the leader's inputs come from ``task.leader`` and ``rng``.
    """
    p = task.params
    leader_inputs = task.leader.sample(rng, episodes, p.horizon)
    controllers = {**task.controllers, task.vehicle: policy}
    out = np.empty((3, p.horizon, episodes, p.n_vehicles))
    inputs = np.empty((p.horizon, episodes, p.n_vehicles))
    channels: list[ChannelState] = []
    initial = task.initial_state(episodes, rng)  # under a channel, its draws from ``rng``
    steps = rollout.iterate(p, controllers, leader_inputs, initial, task.preview, task.safety)
    for k, state, u, _ in steps:
        if k < p.horizon:  # the final state K is never a decision state
            v = state.vehicles
            out[:, k], inputs[k] = (v.spacing_error, v.speed_error, v.acc), u
            if state.channel is not None:
                channels.append(state.channel)
    lead = inputs[..., 0]
    if task.preview:  # the plan past step K - 1 (the model's inputs, clipped by it)
        lead = np.concatenate([lead, leader_inputs[:, p.horizon :].T])
    if not channels:
        return Recording(out, None, lead)
    recorded = RecordedChannel(map_arrays(lambda *a: np.stack(a), *channels), inputs)
    return Recording(out, recorded, lead)
