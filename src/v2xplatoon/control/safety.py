"""A control-barrier safety filter on the gap to the predecessor, for any controller
(docs/safety.md).

:class:`SafetyFilter` caps each follower's input so that, whatever its controller asks
for, the platoon keeps a certificate that full braking from the next step keeps the gap
above ``margin`` even if the predecessor brakes as hard as the model allows. It is closed
form and batched: one pass over ``(B, N-1)`` arrays per step
(:meth:`SafetyFilter.bounds`), used by the roll-out's step loop
(:func:`~v2xplatoon.sim.rollout.rollout` ``safety=``) after each follower's controller
acts: ``u = clip(min(u_controller, u_safe))``.

The barrier (docs/safety.md §2), with ``b = -max(u_min, acc_min)`` the deceleration both
vehicles reach under full braking and the *virtual speed* ``V = v + (acc + b)^+ tau``
(an upper bound on every future speed of a braking first-order-lag vehicle, plus
``b T j`` after ``j`` steps)::

    h = d - margin - headway V_f - max(0, G(V_f) - L_p, tau_p (V_f - v_p))

``G`` bounds the follower's distance to a stop under full braking (the Euler sum of
eq2/eq3), ``L_p`` bounds the predecessor's distance from below when it brakes with its
own lag ``tau_p``, and the last one the closing before the predecessor's lag lets it
decelerate. ``h >= 0`` certifies that braking at ``u_min`` from now on keeps
``d >= margin``. The filter allows the largest input whose next state is certified with
``h_{k+1} >= (1 - gamma) h_k`` (a discrete-time CBF condition); where no input is, it
brakes at ``u_min``.

With ``latch`` every follower is left to ``brake`` for the first ``grace`` seconds; then
the filter remembers, per episode and follower, whether the full-braking certificate
(``brake=full``) has held at some step. From then on that follower is filtered with
``brake=full``, before it with ``brake`` and a steer towards certification
(docs/safety.md §2.4). The memory travels in the state
(``SimState.safety_memory``, :meth:`SafetyFilter.remember`).

Gap and relative speed are on-board (radar) measurements; the predecessor's acceleration
is a V2X field: under a channel the value held is used, lowered by the most its
predecessor's lag can have lowered it over the message's age, and without a message the
filter assumes ``acc_min``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.sim import dynamics
from v2xplatoon.sim.channel import MESSAGE_FIELDS, ChannelState
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.state import SimState, map_arrays

__all__ = ["SafetyFilter", "parse_safety", "SAFETY_KINDS"]

Array = NDArray[np.float64]

_ACC = MESSAGE_FIELDS.index("acc")

STEER_LEVEL = 0.1
"""[m] Level above 0 the latched filter's steer drives an uncertified follower's
full-braking barrier to: ``h_{k+1} - level >= (1 - recover) (h_k - level)``, so that
``h`` crosses 0 in finitely many steps instead of approaching it from below."""
CERTIFIED = -1e-9
"""[m] Barrier value at and above which a follower counts as certified (rounding)."""


@dataclass(frozen=True)
class SafetyFilter:
    """The CBF filter's parameters (docs/safety.md §3); :meth:`bounds` is the step hook.

    Defaults were chosen on validation-seed episodes (docs/safety.md §4).
    """

    headway: float = 0.0
    """Time headway t_h [s] the barrier adds on top of the braking distance: the gap
    kept is at least ``margin + headway V_f`` plus the braking deficit; >= 0."""
    margin: float = 0.5
    """Smallest gap d_min [m] the certificate keeps under full braking; >= 0."""
    gamma: float = 1.0
    """Decay rate of the discrete CBF condition ``h_{k+1} >= (1 - gamma) h_k``, in (0, 1]:
    1 lets the state approach the boundary in one step, smaller values earlier and
    smoother."""
    brake: float = 1.5
    """Deceleration [m/s^2] the barrier lets the predecessor add from now on: it guards
    against the predecessor braking at ``max(brake, its current deceleration)``, capped at
    what the model allows (``inf``, text ``full``: ``-max(u_min, acc_min)``, the
    worst case); > 0."""
    v2x: bool = True
    """Use the predecessor's acceleration (a V2X field; under a channel the message held,
    widened by its age). ``False``: assume it is ``acc_min`` (radar only)."""
    latch: bool = False
    """Latch each follower's certificate (docs/safety.md §2.4): after the first ``grace``
    seconds of the episode (``brake`` alone), once a follower's full-braking barrier
    (``brake=full``) is >= 0 at a step, it is filtered with ``brake=full`` for the rest of
    the episode; until then with ``brake`` and the ``recover`` steer. Text ``latch=on``;
    with ``brake=full`` nothing changes."""
    grace: float = 1.5
    """[s] With ``latch``: how long from the episode's start every follower is left to the
    ``brake`` rule alone, to settle and certify on its own; >= 0."""
    recover: float = 0.05
    """With ``latch``, after ``grace``: the rate at which an uncertified follower's
    full-braking barrier is steered up to :data:`STEER_LEVEL` (the CBF condition of
    ``gamma``, for ``h - STEER_LEVEL``), in (0, 1]."""

    def __post_init__(self) -> None:
        for name in ("headway", "margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"safety: {name} must be >= 0, got {value}")
        if not (self.brake > 0):
            raise ValueError(f"safety: brake must be > 0 [m/s^2] (or full), got {self.brake}")
        if not (math.isfinite(self.grace) and self.grace >= 0):
            raise ValueError(f"safety: grace must be >= 0 [s], got {self.grace}")
        for name in ("gamma", "recover"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 1):
                raise ValueError(f"safety: {name} must be in (0, 1], got {value}")

    def spec(self) -> str:
        """The ``--safety`` text that rebuilds this filter."""
        brake = "full" if math.isinf(self.brake) else f"{self.brake:g}"
        text = (
            f"cbf:headway={self.headway:g},margin={self.margin:g},brake={brake},"
            f"gamma={self.gamma:g},v2x={'on' if self.v2x else 'off'}"
        )
        if self.latch:
            text += f",latch=on,grace={self.grace:g},recover={self.recover:g}"
        return text

    @property
    def latched(self) -> bool:
        """Whether the filter has memory (``latch`` with a finite ``brake``)."""
        return self.latch and not math.isinf(self.brake)

    @cached_property
    def full_braking(self) -> SafetyFilter:
        """The ``brake=full`` filter of the same margins: whose barrier :attr:`latch`
        certifies, and a certified follower's filter."""
        return replace(self, brake=math.inf, latch=False)

    @cached_property
    def _weak(self) -> SafetyFilter:
        """The filter without memory: an uncertified follower's."""
        return replace(self, latch=False)

    @cached_property
    def _steer(self) -> SafetyFilter:
        """The full-braking CBF condition at rate ``recover`` towards ``h >= STEER_LEVEL``
        (``h - STEER_LEVEL`` is the barrier of margin ``margin + STEER_LEVEL``)."""
        return replace(
            self, brake=math.inf, latch=False, gamma=self.recover, margin=self.margin + STEER_LEVEL
        )

    def certified(self, state: SimState, params: PlatoonParams) -> NDArray[np.bool_]:
        """``(B, N-1)``: followers whose full-braking barrier holds now or held at an
        earlier step of the episode (``state.safety_memory``); not to be changed in place.

        A step asks this of one state up to ``N`` times (:meth:`bounds`, :meth:`refine`,
        :meth:`remember`), so the last answer is kept, for the same state objects."""
        key = (state.vehicles, state.channel, state.safety_memory, params)
        memo = self.__dict__.get("_certified_memo")
        if memo is not None and all(a is b for a, b in zip(memo[0], key, strict=True)):
            return memo[1]
        now = self.full_braking.barrier(state, params) >= CERTIFIED
        out = now if state.safety_memory is None else now | state.safety_memory
        self.__dict__["_certified_memo"] = (key, out)  # holds the keys: no id is reused
        return out

    def in_grace(self, k: int, params: PlatoonParams) -> bool:
        """Whether step ``k`` is within the first ``grace`` seconds (``brake`` alone)."""
        return k * params.dt < self.grace - 1e-12

    def remember(self, state: SimState, k: int, params: PlatoonParams) -> NDArray[np.bool_] | None:
        """What the state after step ``k`` carries (``SimState.safety_memory``): with
        ``latch`` and past the grace, :meth:`certified`; else ``None`` (nothing kept)."""
        if not self.latched or self.in_grace(k, params):
            return None
        return self.certified(state, params)

    def barrier(self, state: SimState, params: PlatoonParams) -> Array:
        """``(B, N-1)`` barrier value ``h`` [m] of every follower (column j: follower j+1);
        ``>= 0``: full braking from now on keeps its gap ``>= margin``."""
        m = _Measured.of(state, params, self.v2x)
        return self._h(m.gap, m.vf, m.af, m.vp, m.ap, m, params)

    def bounds(
        self,
        state: SimState,
        k: int,
        params: PlatoonParams,
        leader_u: Array | None = None,
        applied: Array | None = None,
    ) -> Array:
        """``(B, N)`` largest input [m/s^2] each follower may apply at step ``k`` (column 0,
        the leader, is ``+inf``): the :class:`~v2xplatoon.sim.rollout.InputFilter` hook.

        ``leader_u (B,)``: the leader's input of step ``k``, which follower 1 receives
        before it decides (paper Sec. IV-B); without a channel and with ``v2x`` it raises
        the braking assumed of the leader (docs/safety.md §2.2). ``applied (B, N)``: the
        inputs already decided at step ``k`` (NaN: not yet), used the same way for every
        follower whose predecessor has decided (:meth:`refine`).
        """
        if self.latched:
            if self.in_grace(k, params):
                return self._weak.bounds(state, k, params, leader_u, applied)
            return self._latched_bounds(state, k, params, leader_u, applied)
        m = _Measured.of(state, params, self.v2x)
        b, dt, hold = m.b, params.dt, m.hold
        target: Array | float = 0.0
        if self.gamma < 1.0:  # eq. of docs/safety.md §2: h_{k+1} >= (1 - gamma) h_k
            target = (1.0 - self.gamma) * self._h(m.gap, m.vf, m.af, m.vp, m.ap, m, params)
        # the next step's state, whatever the follower commands now (eq2-eq4)
        gap1 = m.gap + dt * (m.vp - m.vf)
        vf1 = np.maximum(m.vf + dt * m.af, 0.0)
        vp1 = m.vp + dt * m.ap
        vp1 = np.maximum(vp1, 0.0) if hold else vp1
        ap1 = m.ap + (dt / m.tau_p) * (-b - m.ap)  # the predecessor brakes at full from now
        room = gap1 - self.margin - target
        lower = _pred_travel(vp1, ap1, m.tau_p, b, dt)
        v_full = _largest_virtual_speed(room, lower, vp1, m.tau_p, self.headway, b, dt)
        u_safe = self._cap(v_full, vf1, room, m, params)
        if math.isinf(self.brake):
            return _with_leader(u_safe)
        # a weaker predecessor braking (docs/safety.md §2.2): at least as hard as it brakes
        # now, and as its own filter makes it brake (its cap, this step); a cap lowered in
        # one pass raises the next follower's assumption in the next, at most N - 2 passes
        bp = self._brake_p(m.ap, b)
        if leader_u is not None and self.v2x and state.channel is None:
            bp[:, 0] = np.minimum(np.maximum(bp[:, 0], -np.asarray(leader_u)), b)
        if applied is not None and self.v2x and state.channel is None:
            known = -np.asarray(applied, dtype=np.float64)[:, :-1]  # predecessor's input
            bp = np.where(np.isnan(known), bp, np.minimum(np.maximum(bp, known), b))
        for _ in range(u_safe.shape[1]):
            v_star = np.maximum(v_full, _largest_partial(room, vp1, bp, self.headway, b, dt))
            u_safe = self._cap(v_star, vf1, room, m, params)
            forced = np.minimum(np.maximum(-u_safe[:, :-1], bp[:, 1:]), b)
            if np.array_equal(forced, bp[:, 1:]):
                break
            bp = np.concatenate([bp[:, :1], forced], axis=1)
        return _with_leader(u_safe)

    def _latched_bounds(
        self,
        state: SimState,
        k: int,
        params: PlatoonParams,
        leader_u: Array | None,
        applied: Array | None,
    ) -> Array:
        """:meth:`bounds` with ``latch`` after the grace: ``brake=full``'s caps where
        :meth:`certified`, elsewhere the filter without memory's lowered by the steer (each
        computed only where some follower needs it)."""
        certified = self.certified(state, params)
        caps = self.full_braking.bounds(state, k, params, leader_u)
        rows = np.flatnonzero(~certified.all(axis=1))  # episodes with an uncertified follower
        if rows.size == 0:
            return caps
        sub = state if rows.size == certified.shape[0] else map_arrays(lambda x: x[rows], state)
        lead = None if leader_u is None else np.asarray(leader_u)[rows]
        weak = self._weak.bounds(sub, k, params, lead, None if applied is None else applied[rows])
        weak = np.minimum(weak, self._steer.bounds(sub, k, params, lead))
        caps[rows, 1:] = np.where(certified[rows], caps[rows, 1:], weak[:, 1:])
        return caps

    def refine(
        self, state: SimState, k: int, params: PlatoonParams, u: Array, j: int, caps: Array
    ) -> None:
        """Lower follower ``j + 1``'s cap in ``caps (B, N)`` (in place) once vehicle ``j``
        has applied ``u[:, j]``: where it brakes harder than :attr:`brake`, the cap is
        recomputed with that input as the braking assumed of the predecessor
        (docs/safety.md §2.2). The inputs of step ``k`` reach every later follower before
        it decides (paper Sec. IV-B); under a channel, where they may be late or lost, and
        with ``v2x`` off or ``brake=full`` nothing changes. With ``latch`` only an
        uncertified follower's cap is refined.
        """
        if not 1 <= j < params.n_vehicles - 1:
            return
        if state.channel is not None or not self.v2x or math.isinf(self.brake):
            return
        if self.latched and self.in_grace(k, params):
            self._weak.refine(state, k, params, u, j, caps)
            return
        if self.latched:
            if not (-u[:, j] > self.brake).any():  # the refinement below changes nothing
                return
            certified = self.certified(state, params)[:, j]
            if certified.all():
                return
            trial = caps.copy()
            self._weak.refine(state, k, params, u, j, trial)
            caps[:, j + 1] = np.where(certified, caps[:, j + 1], trial[:, j + 1])
            return
        rows = np.flatnonzero(-u[:, j] > self.brake)
        if rows.size == 0:
            return
        sub = SimState(type(state.vehicles)(*(f[rows] for f in state.vehicles)))
        known = np.full((rows.size, params.n_vehicles), np.nan)
        known[:, : j + 1] = u[rows, : j + 1]
        new = self.bounds(sub, k, params, u[rows, 0], known)[:, j + 1]
        caps[rows, j + 1] = np.minimum(caps[rows, j + 1], new)

    def _cap(
        self, v_star: Array, vf1: Array, room: Array, m: _Measured, params: PlatoonParams
    ) -> Array:
        """``(B, N-1)`` largest input [m/s^2] whose next virtual speed is at most
        ``v_star`` (``u_min`` where none is)."""
        b, dt = m.b, params.dt
        acc1_max = (v_star - vf1) / m.tau_f - b
        if m.hold:  # a car held at 0 m/s with acc <= 0 has virtual speed 0 (no travel)
            acc1_max = np.where(vf1 <= 0.0, np.maximum(acc1_max, 0.0), acc1_max)
        feasible = (room >= 0.0) & (acc1_max >= -b)
        u_safe = m.af + (m.tau_f / dt) * (acc1_max - m.af)  # inverts eq4's Euler step
        return np.where(feasible, u_safe, params.u_min)

    def _h(
        self,
        gap: Array,
        vf: Array,
        af: Array,
        vp: Array,
        ap: Array,
        m: _Measured,
        params: PlatoonParams,
    ) -> Array:
        b, dt = m.b, params.dt
        vv = vf + np.maximum(af + b, 0.0) * m.tau_f
        if m.hold:
            vv = np.where((vf <= 0.0) & (af <= 0.0), 0.0, vv)
        deficit = _stop_distance(vv, b, dt) - _pred_travel(vp, ap, m.tau_p, b, dt)
        bump = m.tau_p * np.maximum(vv - vp, 0.0)
        closing = np.maximum(np.maximum(deficit, bump), 0.0)
        if not math.isinf(self.brake):  # a weaker predecessor braking: the smaller bound holds
            closing = np.minimum(closing, _closing_partial(vv, vp, self._brake_p(ap, b), b, dt))
        return gap - self.margin - self.headway * np.maximum(vv, 0.0) - closing

    def _brake_p(self, ap: Array, b: float) -> Array:
        """``(B, N-1)`` deceleration [m/s^2] the predecessor is assumed to reach at most."""
        return np.minimum(np.maximum(self.brake, -ap), b)


@dataclass(frozen=True)
class _Measured:
    """What the filter measures of every follower, ``(B, N-1)`` (column j: follower j+1)."""

    gap: Array
    vf: Array
    af: Array
    vp: Array
    ap: Array
    """A lower bound on the predecessor's acceleration now [m/s^2]."""
    tau_f: Array
    tau_p: Array
    b: float
    hold: bool

    @classmethod
    def of(cls, state: SimState, params: PlatoonParams, v2x: bool) -> _Measured:
        veh = state.vehicles
        tau = np.asarray(params.driveline_tau, dtype=np.float64)
        b = -max(params.u_min, params.acc_min)
        if b <= 0:
            raise ValueError(
                f"safety: needs max(u_min, acc_min) < 0 (a vehicle that can brake), got "
                f"u_min = {params.u_min}, acc_min = {params.acc_min}"
            )
        if not v2x:
            ap = np.full_like(veh.acc[:, :-1], params.acc_min)
        elif state.channel is None:
            ap = veh.acc[:, :-1]
        else:
            ap = _held_pred_acc(state.channel, params, tau)
        return cls(
            gap=dynamics.gaps(veh, params),
            vf=veh.velocity[:, 1:],
            af=veh.acc[:, 1:],
            vp=veh.velocity[:, :-1],
            ap=ap,
            tau_f=tau[1:],
            tau_p=tau[:-1],
            b=b,
            hold=params.standstill_mode == "hold",
        )


def _with_leader(u_safe: Array) -> Array:
    """``(B, N)`` caps: ``+inf`` for the leader, then the followers' ``u_safe (B, N-1)``."""
    out = np.full((u_safe.shape[0], u_safe.shape[1] + 1), np.inf)
    out[:, 1:] = u_safe
    return out


def _held_pred_acc(ch: ChannelState, params: PlatoonParams, tau: Array) -> Array:
    """``(B, N-1)``: the predecessor's acceleration as follower ``j+1`` holds it, lowered
    by the most eq4 lets it fall over the message's age (``acc_min`` without a message)."""
    n = params.n_vehicles
    batch = ch.clock.shape[0]
    out = np.full((batch, n - 1), params.acc_min)
    positions = ch.link_positions()
    drop = (params.dt / tau[:-1]) * (params.acc_max - params.u_min)  # per step, eq4
    for i in range(1, n):  # a vectorised assignment per follower
        m = positions.get((i - 1) * n + i)
        if m is None:  # the link is not simulated: no V2X value of the predecessor
            continue
        age = np.maximum(ch.clock - ch.stamp[:, m], 0).astype(np.float64)
        out[:, i - 1] = np.maximum(ch.held[:, m, _ACC] - age * drop[i - 1], params.acc_min)
    return out


def _stop_distance(vv: Array, b: float, dt: float) -> Array:
    """Upper bound [m] on the Euler distance ``T sum_j max(V - b T j, 0)`` to a stop from
    virtual speed ``vv`` (exact up to ``b T^2 / 8``)."""
    return np.where(vv > 0.0, vv * vv / (2 * b) + 0.5 * dt * vv + b * dt * dt / 8, 0.0)


def _pred_travel(vp: Array, ap: Array, tau_p: Array, b: float, dt: float) -> Array:
    """Lower bound [m] on the predecessor's distance to a stop when it brakes at full from
    speed ``vp`` and acceleration ``ap`` through its lag ``tau_p`` (docs/safety.md §2)."""
    lag = np.maximum(ap + b, 0.0) * tau_p
    vv = vp + (ap + b) * tau_p
    n = np.maximum(np.ceil(vv / (b * dt)), 0.0)  # steps with a positive braking speed
    euler = dt * (n * vv - b * dt * n * (n - 1) / 2)
    rho = 1.0 - dt / tau_p
    return np.maximum(euler - lag * (1.0 - rho**n), 0.0)


def _largest_virtual_speed(
    room: Array, lower: Array, vp: Array, tau_p: Array, headway: float, b: float, dt: float
) -> Array:
    """The largest virtual speed ``V >= 0`` with
    ``headway V + max(0, G(V) - lower, tau_p (V - vp)) <= room`` (0 where none is).

    The left side grows with ``V``; each of its three pieces is linear or quadratic in
    ``V``, so the answer is the smallest of their roots (closed form).
    """

    def quad(lin: Any, rhs: Array) -> Array:  # largest V with V^2/(2b) + lin V <= rhs
        disc = lin * lin + 2 * rhs / b
        return b * (np.sqrt(np.maximum(disc, 0.0)) - lin)

    v1 = room / headway if headway > 0 else np.full_like(room, np.inf)
    v2 = (room + tau_p * vp) / (headway + tau_p)
    v3 = quad(headway + 0.5 * dt, room + lower - b * dt * dt / 8)
    return np.maximum(np.minimum(np.minimum(v1, v2), v3), 0.0)


def _closing_partial(vv: Array, vp: Array, bp: Array, b: float, dt: float) -> Array:
    """Upper bound [m] on how much the gap can shrink when the follower brakes at ``b`` from
    virtual speed ``vv`` and the predecessor at no more than ``bp < b`` from ``vp``: the
    relative speed ``vv - vp`` falls by ``b - bp`` per second (docs/safety.md §2).
    ``inf`` where ``bp >= b``."""
    rel = np.maximum(vv - vp, 0.0)
    db = b - bp
    with np.errstate(divide="ignore", invalid="ignore"):
        out = rel * rel / (2 * db) + 0.5 * dt * rel + db * dt * dt / 8
    return np.where(db > 0, np.where(rel > 0, out, 0.0), np.inf)


def _largest_partial(
    room: Array, vp: Array, bp: Array, headway: float, b: float, dt: float
) -> Array:
    """The largest virtual speed with ``headway V + closing_partial(V) <= room``
    (``-inf`` where none is): the root of a quadratic in ``x = V - vp``."""
    db = b - bp
    lin = 0.5 * dt + headway
    rhs = room - headway * vp - db * dt * dt / 8
    with np.errstate(divide="ignore", invalid="ignore"):
        x = db * (np.sqrt(np.maximum(lin * lin + 2 * rhs / db, 0.0)) - lin)
        below = room / headway if headway > 0 else np.full_like(room, np.inf)
    above = vp + np.maximum(x, 0.0)
    v_star = np.where(rhs >= 0, above, np.minimum(below, vp))
    return np.where((db > 0) & (room >= 0), v_star, -np.inf)


SAFETY_KINDS = {"cbf": SafetyFilter}
"""Filter kinds by ``--safety`` name."""


def parse_safety(text: str | None) -> SafetyFilter | None:
    """``--safety`` text -> filter: ``None``/``""``/``"none"`` -> ``None``; ``"cbf"`` -> the
    defaults; ``"cbf:headway=1.0,margin=2.0,brake=full,gamma=0.5,v2x=off"`` sets fields.

    Raises ``ValueError`` (one line naming the field) for an unknown kind or field or a bad
    value.
    """
    if text is None or text.strip() in ("", "none"):
        return None
    kind, _, rest = text.strip().partition(":")
    if kind not in SAFETY_KINDS:
        raise ValueError(f"safety: unknown filter {kind!r}; available: {sorted(SAFETY_KINDS)}")
    allowed = [f.name for f in fields(SafetyFilter)]
    values: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        name, eq, raw = item.partition("=")
        name = name.strip()
        if name not in allowed:
            raise ValueError(f"safety: unknown parameter {name!r}; allowed: {allowed}")
        if not eq:
            raise ValueError(f"safety: {name} needs a value ({name}=...)")
        raw = raw.strip()
        if name == "brake" and raw == "full":
            values[name] = math.inf
            continue
        if name in ("v2x", "latch"):
            if raw not in ("on", "off"):
                raise ValueError(f"safety: {name} must be on or off, got {raw!r}")
            values[name] = raw == "on"
            continue
        try:
            values[name] = float(raw)
        except ValueError:
            raise ValueError(f"safety: {name} must be a number, got {raw!r}") from None
    return SAFETY_KINDS[kind](**values)
