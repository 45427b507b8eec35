"""A V2X channel between the vehicles: delay, packet loss and age of information (docs/channel.md).

Every vehicle ``s`` broadcasts one message per step ``k``, ``[e_p, e_v, acc, u]``
of that step. Per link ``s -> r`` the message is lost (Bernoulli, or a
Gilbert-Elliott chain with bursts) or arrives ``d`` steps later (``d`` fixed or
drawn from a distribution). Receiver ``r`` holds the newest message it has of
every sender (hold-last-value); an SSDP's fields of other vehicles are read from
these held messages, the receiver's own state never goes through the channel.

The message of step ``k`` follows the coordinated decision order (paper Sec.
IV-B; docs/channel.md §2): its state part is known at the start of step ``k``
and its input once the sender has decided. With delay 0 a receiver deciding
after the sender in step ``k`` therefore sees ``u_k`` of the sender, as without
a channel; :func:`observe` reads those inputs from the step's ``u`` and
:func:`end_step` commits them to the held / in-flight messages.

Everything here is pure: a :class:`ChannelState` (a NamedTuple of ``(B, ...)``
arrays, a field of :class:`~v2xplatoon.sim.state.SimState`) goes in, a new one
comes out. Randomness is counter based: a uniform is a hash of the episode's
``key (B,)``, the channel's step counter, the link and the purpose of the draw,
so the draws of an episode depend on its key only - never on the controllers
(common random numbers) - and rows can be sliced and stacked freely.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.memory import channel_bytes, check_memory
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.ssdp import SSDP, get_ssdp, history_depth, is_history, with_age

__all__ = [
    "ChannelConfig",
    "ChannelState",
    "parse_channel",
    "observed_ssdp",
    "channel_keys",
    "channel_links",
    "channel_history",
    "all_links",
    "test_keys",
    "init_channel",
    "end_step",
    "observe",
    "ages",
    "perfect_state",
    "stationary_state",
    "NEVER",
    "MESSAGE_FIELDS",
]

Array = NDArray[np.float64]

MESSAGE_FIELDS = ("e_p", "e_v", "acc", "u")
"""The fields of a message, in the order of the last axis of :attr:`ChannelState.held`."""
NEVER = -(10**9)
"""Stamp of a held message before the first one arrived (its age is ``age_max``)."""
_U = 3  # index of u in a message
MAX_DELAY = int(np.iinfo(np.int8).max)
"""Largest delay [steps]: :attr:`ChannelState.delays` stores delays as int8 (``-1``: lost)."""


@dataclass(frozen=True)
class ChannelConfig:
    """Parameters of the channel (text syntax: :func:`parse_channel`).

    The defaults are the perfect channel: no loss, no delay, no age feature.
    """

    delay: int = 0
    """Delay [steps]: fixed, or the largest delay when ``delay_min`` is set (``delay=1..3``)."""
    delay_min: int | None = None
    """Smallest delay [steps] of a delay uniform over ``delay_min..delay``; ``None``: fixed."""
    delay_pmf: tuple[float, ...] | None = None
    """Probabilities of delays ``0, 1, ..., len - 1`` [steps] (``delay_pmf=0.6/0.3/0.1``);
    replaces ``delay`` / ``delay_min`` when given."""
    loss: float = 0.0
    """Mean packet-loss probability per link and message, in ``[0, 1)``."""
    burst: float = 1.0
    """Mean length of a loss burst [packets] of the Gilbert-Elliott chain; ``1``: i.i.d.
    Bernoulli losses (docs/channel.md §3)."""
    age: bool = False
    """Whether observations carry the age of every sender's newest held message."""
    age_max: int = 10
    """Ages are clipped to ``0..age_max`` [steps]; also the age of 'nothing received yet'."""
    randomize: bool = False
    """Training only: per episode draw loss ~ U(0, loss), burst ~ U(1, burst) and a fixed
    delay uniform over ``0..max_delay`` (docs/channel.md §6)."""

    def __post_init__(self) -> None:
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(f"channel.delay: must be an integer >= 0 [steps], got {self.delay!r}")
        if self.delay_min is not None and not (
            isinstance(self.delay_min, int) and 0 <= self.delay_min <= self.delay
        ):
            raise ValueError(
                f"channel.delay: range needs 0 <= low <= high, got {self.delay_min}..{self.delay}"
            )
        if self.delay_pmf is not None:
            pmf = tuple(float(p) for p in self.delay_pmf)
            if not pmf or any(not (math.isfinite(p) and p >= 0) for p in pmf):
                raise ValueError(f"channel.delay_pmf: needs probabilities >= 0, got {pmf}")
            if abs(sum(pmf) - 1.0) > 1e-9:
                raise ValueError(f"channel.delay_pmf: probabilities must sum to 1, got {sum(pmf)}")
            object.__setattr__(self, "delay_pmf", pmf)
        if not (isinstance(self.loss, int | float) and 0.0 <= self.loss < 1.0):
            raise ValueError(f"channel.loss: must be in [0, 1), got {self.loss!r}")
        if (
            not (isinstance(self.burst, int | float) and math.isfinite(self.burst))
            or self.burst < 1
        ):
            raise ValueError(f"channel.burst: must be >= 1 [packets], got {self.burst!r}")
        if self.burst > 1 and self.loss > 0 and self.loss / (1 - self.loss) > self.burst:
            raise ValueError(
                f"channel.burst: a Gilbert-Elliott chain with mean loss {self.loss} needs "
                f"burst >= loss / (1 - loss) = {self.loss / (1 - self.loss):.3g}, got {self.burst}"
            )
        if not isinstance(self.age_max, int) or self.age_max < 1:
            raise ValueError(f"channel.age_max: must be an integer >= 1, got {self.age_max!r}")
        if self.max_delay > MAX_DELAY:
            key = "delay_pmf" if self.delay_pmf is not None else "delay"
            raise ValueError(
                f"channel.{key}: the largest delay must be <= {MAX_DELAY} [steps] (delays are "
                f"stored as int8), got {self.max_delay}"
            )

    @property
    def max_delay(self) -> int:
        """Largest possible delay [steps]."""
        return len(self.delay_pmf) - 1 if self.delay_pmf is not None else self.delay

    def pmf(self) -> Array:
        """``(max_delay + 1,)`` probabilities of the delays ``0..max_delay``."""
        if self.delay_pmf is not None:
            return np.asarray(self.delay_pmf)
        out = np.zeros(self.delay + 1)
        lo = self.delay if self.delay_min is None else self.delay_min
        out[lo:] = 1.0 / (self.delay - lo + 1)
        return out

    @property
    def is_perfect(self) -> bool:
        """No loss and delay 0 always (the age feature may still be on)."""
        return self.loss == 0.0 and self.max_delay == 0

    @property
    def draws_nothing(self) -> bool:
        """Perfect and not randomised: its state needs no random draws (training under it
        consumes the same random numbers as training without a channel)."""
        return self.is_perfect and not self.randomize

    @property
    def fixed_delay(self) -> int | None:
        """The delay when it is fixed, else ``None``."""
        pmf = self.pmf()
        nz = np.flatnonzero(pmf)
        return int(nz[0]) if nz.size == 1 else None

    def transition(self) -> tuple[float, float]:
        """``(P(bad next | good), P(good next | bad))`` of the loss chain (docs/channel.md §3).

        A message is lost iff the chain is bad; its stationary P(bad) is ``loss``.
        Bernoulli (``burst = 1``) is the memoryless chain ``(loss, 1 - loss)``.
        """
        if self.burst == 1.0 or self.loss == 0.0:
            return float(self.loss), float(1.0 - self.loss)
        b = 1.0 / self.burst
        return float(self.loss * b / (1.0 - self.loss)), b

    @property
    def delivery(self) -> float:
        """Delivery ratio ``1 - loss``."""
        return 1.0 - self.loss

    def spec(self) -> str:
        """The text of this config (:func:`parse_channel` syntax; ``"perfect"`` for the
        defaults)."""
        parts = []
        if self.delay_pmf is not None:
            parts.append("delay_pmf=" + "/".join(f"{p:g}" for p in self.delay_pmf))
        elif self.delay_min is not None:
            parts.append(f"delay={self.delay_min}..{self.delay}")
        elif self.delay:
            parts.append(f"delay={self.delay}")
        if self.loss:
            parts.append(f"loss={self.loss:g}")
        if self.burst != 1.0:
            parts.append(f"burst={self.burst:g}")
        if self.age:
            parts.append("age=on")
        if self.age_max != 10:
            parts.append(f"age_max={self.age_max}")
        if self.randomize:
            parts.append("randomize=on")
        return ",".join(parts) or "perfect"

    def to_dict(self) -> dict[str, Any]:
        """A TOML/JSON-friendly dict (``[channel]`` table); ``None`` entries left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ChannelConfig:
        """From a ``[channel]`` table; unknown keys are rejected with the allowed ones."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ValueError(f"channel: unknown key(s) {unknown}; allowed: {allowed}")
        conv = dict(data)
        if "delay" in conv and isinstance(conv["delay"], str):
            conv.update(_parse_delay(conv.pop("delay")))
        if conv.get("delay_pmf") is not None:
            conv["delay_pmf"] = tuple(conv["delay_pmf"])
        for key in ("loss", "burst"):
            if isinstance(conv.get(key), int) and not isinstance(conv.get(key), bool):
                conv[key] = float(conv[key])
        return cls(**conv)


def _parse_delay(text: str) -> dict[str, Any]:
    lo, sep, hi = text.partition("..")
    try:
        if sep:
            return {"delay_min": int(lo), "delay": int(hi)}
        return {"delay": int(text)}
    except ValueError:
        raise ValueError(
            f"channel.delay: needs an integer or a range LOW..HIGH [steps], got {text!r}"
        ) from None


_ON = {"on": True, "true": True, "1": True, "off": False, "false": False, "0": False}


def parse_channel(text: str | ChannelConfig | None) -> ChannelConfig | None:
    """Channel text -> :class:`ChannelConfig`; ``None`` / ``""`` / ``"none"`` -> ``None``.

    The edges (the CLI's ``--channel``, the envs' ``channel=``) call it once; the library
    takes the :class:`ChannelConfig` (a config passes through unchanged).

    Syntax: comma-separated ``key=value`` with keys ``delay`` (``2`` or ``1..3``),
    ``delay_pmf`` (``0.6/0.3/0.1``), ``loss``, ``burst``, ``age`` (``on``/``off``),
    ``age_max``, ``randomize``; ``"perfect"`` is the default config.
    Example: ``delay=2,loss=0.1,burst=3,age=on``.
    """
    if text is None or isinstance(text, ChannelConfig):
        return text
    text = text.strip()
    if text in ("", "none"):
        return None
    if text == "perfect":
        return ChannelConfig()
    data: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, value = (s.strip() for s in item.partition("="))
        if not sep or not key or not value:
            raise ValueError(f"channel: needs key=value items, got {item!r} in {text!r}")
        if key in data or (key == "delay" and "delay_min" in data):
            raise ValueError(f"channel: key {key!r} given twice")
        try:
            if key == "delay":
                data.update(_parse_delay(value))
            elif key == "delay_pmf":
                data[key] = tuple(float(p) for p in value.split("/"))
            elif key in ("loss", "burst"):
                data[key] = float(value)
            elif key == "age_max":
                data[key] = int(value)
            elif key in ("age", "randomize"):
                if value.lower() not in _ON:
                    raise ValueError(f"channel.{key}: must be on or off, got {value!r}")
                data[key] = _ON[value.lower()]
            else:
                data[key] = value  # rejected below with the allowed keys
        except ValueError as exc:
            if str(exc).startswith("channel."):
                raise
            raise ValueError(f"channel.{key}: cannot read {value!r}") from None
    return ChannelConfig.from_dict(data)


def observed_ssdp(ssdp: str | SSDP, channel: ChannelConfig | None) -> SSDP:
    """The SSDP a vehicle configured with ``ssdp`` observes under ``channel``.

    With the channel's age feature on (``age=on``) that is the age variant of ``ssdp``
    clipped at ``channel.age_max`` (:func:`~v2xplatoon.sim.ssdp.with_age`; docs/channel.md
    §4), unless ``ssdp`` has age columns already; otherwise ``ssdp`` itself. The tasks,
    the run folders' policies and the evaluations all decide the variant here.
    """
    s = get_ssdp(ssdp)
    if channel is not None and channel.age and not s.age_max:
        return with_age(s, channel.age_max)
    return s


class ChannelState(NamedTuple):
    """The channel's state for ``B`` episodes of ``N`` vehicles.

    Only the ``M`` links sender -> receiver that some vehicle's SSDP reads are simulated
    (``link``, the same in every row; :func:`channel_links`). Their draws are indexed by
    the link itself, so a link behaves the same whichever other links are simulated.
    ``L = max(max_delay, 1, history + 1)`` lags are kept: lag 0 is the current step, lag
    ``l`` the step ``l`` back. A message is the sender's (the same for every receiver), so
    it is stored once per sender (``sent``); a sender's log of it also gives the sender's
    own past inputs (``act<h>`` columns, ``history``: :func:`channel_history`). A field of
    :class:`~v2xplatoon.sim.state.SimState`.
    """

    key: NDArray[np.uint64]
    """``(B,)`` random key of each episode (counter-based draws)."""
    clock: NDArray[np.int64]
    """``(B,)`` the channel's step counter (stamps and draws are indexed by it)."""
    trans: Array
    """``(B, 2)``: P(bad next | good), P(good next | bad) of the loss chain, per episode."""
    delay_cdf: Array
    """``(B, D + 1)`` cumulative probabilities of the delays ``0..D``, per episode."""
    link: NDArray[np.int16]
    """``(B, M)`` simulated links as ``sender * N + receiver``."""
    bad: NDArray[np.bool_]
    """``(B, M)`` loss-chain state of the current step: its message is lost iff bad."""
    delays: NDArray[np.int8]
    """``(B, L, M)`` delay [steps] of the message sent ``l`` steps back, ``-1`` if lost."""
    sent: Array
    """``(B, L, N, 4)`` each sender's message ``[e_p, e_v, acc, u]`` of ``l`` steps back (the
    current one's ``u`` is committed at the end of the step)."""
    held: Array
    """``(B, M, 4)`` newest message each link's receiver holds of its sender."""
    stamp: NDArray[np.int64]
    """``(B, M)`` send step of the held message (:data:`NEVER` before the first)."""

    @property
    def delay(self) -> NDArray[np.int8]:
        """``(B, M)`` delay of the current step's message, ``-1`` if lost."""
        return self.delays[:, 0]

    @property
    def n_vehicles(self) -> int:
        """``N``."""
        return int(self.sent.shape[2])

    def link_positions(self) -> dict[int, int]:
        """``{sender * N + receiver: position}`` of every simulated link."""
        return {int(lk): m for m, lk in enumerate(self.link[0])}

    def link_index(
        self, sender: int, receiver: int, positions: Mapping[int, int] | None = None
    ) -> int:
        """Position of link ``sender -> receiver`` among the simulated links (``positions``:
        :meth:`link_positions`, when one caller looks up many links)."""
        pos = self.link_positions() if positions is None else positions
        m = pos.get(sender * self.n_vehicles + receiver)
        if m is None:
            raise ValueError(
                f"channel: link {sender} -> {receiver} is not simulated (the channel was "
                "built for other SSDPs; see channel_links)"
            )
        return m

    def dense(self, values: NDArray[Any], fill: Any = 0) -> NDArray[Any]:
        """``values (B, M, ...)`` per link scattered to ``(B, N, N, ...)`` [sender, receiver],
        ``fill`` where a link is not simulated."""
        n = self.n_vehicles
        out = np.full((values.shape[0], n * n, *values.shape[2:]), fill, dtype=values.dtype)
        out[:, self.link[0]] = values
        return out.reshape(values.shape[0], n, n, *values.shape[2:])


def channel_links(
    n_vehicles: int, observers: Mapping[int, Any] | Iterable[tuple[int, Any]]
) -> tuple[int, ...]:
    """Links ``sender * N + receiver`` that the SSDPs of ``observers`` (vehicle -> SSDP or
    controller with an ``ssdp``) read, sorted; own columns need none."""
    items = observers.items() if isinstance(observers, Mapping) else observers
    out = set()
    for i, obj in items:
        ssdp: Any = getattr(obj, "ssdp", obj)
        for j, _ in ssdp.columns(i, n_vehicles):
            if j != i:
                out.add(j * n_vehicles + i)
    return tuple(sorted(out))


def channel_history(
    n_vehicles: int, observers: Mapping[int, Any] | Iterable[tuple[int, Any]]
) -> int:
    """How many past inputs of their own the SSDPs of ``observers`` read (``act<h>``
    columns; :func:`~v2xplatoon.sim.ssdp.history_depth`): the log of sent messages keeps
    ``L = max(max_delay, 1, history + 1)`` lags."""
    items = observers.items() if isinstance(observers, Mapping) else observers
    return max(
        (history_depth(getattr(obj, "ssdp", obj), i, n_vehicles) for i, obj in items), default=0
    )


def _lags(cfg: ChannelConfig, history: int) -> int:
    """``L``: the lags of sent messages kept (:class:`ChannelState`)."""
    if not (isinstance(history, int) and history >= 0):
        raise ValueError(f"history: must be an integer >= 0 [steps], got {history!r}")
    return max(cfg.max_delay, 1, history + 1)


def all_links(n_vehicles: int) -> tuple[int, ...]:
    """Every link between two different vehicles."""
    n = n_vehicles
    return tuple(s * n + r for s in range(n) for r in range(n) if s != r)


def channel_keys(rng: np.random.Generator, batch: int) -> NDArray[np.uint64]:
    """``(batch,)`` episode keys from ``rng``."""
    return rng.integers(0, np.iinfo(np.int64).max, size=batch, dtype=np.int64).astype(np.uint64)


def test_keys(seed: int, batch: int) -> NDArray[np.uint64]:
    """``(batch,)`` keys of test set ``seed``: from the seed's own child
    (``SeedSequence(seed).spawn``), independent of the leader's inputs drawn from ``seed``."""
    child = np.random.SeedSequence(seed).spawn(1)[0]
    return channel_keys(np.random.default_rng(child), batch)


_M1, _M2, _GOLD = (
    np.uint64(0xBF58476D1CE4E5B9),
    np.uint64(0x94D049BB133111EB),
    np.uint64(0x9E3779B97F4A7C15),
)


def _mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """splitmix64's finaliser, element-wise (wrapping uint64 arithmetic)."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
        return x ^ (x >> np.uint64(31))


def _uniform(
    key: NDArray[np.uint64], clock: NDArray[np.int64], stream: int, link: NDArray[np.int16]
) -> Array:
    """``(B, M)`` uniforms in [0, 1) indexed by episode key, step, purpose and link id."""
    ids = link[0].astype(np.uint64)[None, :]
    with np.errstate(over="ignore"):
        c = clock.astype(np.uint64) * np.uint64(4) + np.uint64(stream)
        x = _mix(key + _GOLD * (c + np.uint64(1)))[:, None]
        x = _mix(x + _GOLD * (ids + np.uint64(1)))
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 2.0**53)


_S_INIT, _S_CHAIN, _S_DELAY = 0, 1, 2


def _message(vehicles: PlatoonState) -> Array:
    """``(B, N, 4)`` state part of every vehicle's message (u not known yet: 0)."""
    v = vehicles
    return np.stack([v.spacing_error, v.speed_error, v.acc, np.zeros_like(v.acc)], axis=-1)


def _draw_delay(
    cdf: Array, uniform: Callable[[], Array], shape: tuple[int, ...]
) -> NDArray[np.int8]:
    """``shape = (B, M)`` delays from per-episode CDFs ``(B, D + 1)`` (inverse CDF); a
    degenerate (fixed) delay draws no uniforms."""
    inner = cdf[:, :-1]
    if np.all((inner == 0.0) | (inner == 1.0)):
        return np.broadcast_to((inner < 1.0).sum(axis=1)[:, None], shape).astype(np.int8)
    u = uniform()
    return (u[..., None] >= inner[:, None, :]).sum(axis=-1).astype(np.int8)


def _start_step(ch: ChannelState, vehicles: PlatoonState, owned: bool = False) -> ChannelState:
    """Draw the current step's delays and send the state parts of its messages (lag 0).

    ``owned``: ``ch.delays`` and ``ch.sent`` are fresh arrays that may be written.
    """
    shape = ch.stamp.shape
    d = _draw_delay(ch.delay_cdf, lambda: _uniform(ch.key, ch.clock, _S_DELAY, ch.link), shape)
    delays = ch.delays if owned else ch.delays.copy()
    delays[:, 0] = np.where(ch.bad, np.int8(-1), d)
    msg = _message(vehicles)
    sent = ch.sent if owned else ch.sent.copy()
    sent[:, 0] = msg
    arrive = delays[:, 0] == 0
    if not arrive.any():
        return ch._replace(delays=delays, sent=sent)
    senders = ch.link[0] // ch.n_vehicles
    held = np.where(arrive[..., None], msg[:, senders], ch.held)
    stamp = np.where(arrive, ch.clock[:, None], ch.stamp)
    return ch._replace(delays=delays, sent=sent, held=held, stamp=stamp)


def _per_episode(
    cfg: ChannelConfig, batch: int, rng: np.random.Generator | None
) -> tuple[Array, Array]:
    """``(trans (B, 2), delay_cdf (B, D + 1))``; drawn per episode when ``cfg.randomize``."""
    d = cfg.max_delay
    if not cfg.randomize:
        trans = np.tile(np.asarray(cfg.transition()), (batch, 1))
        cdf = np.tile(np.cumsum(cfg.pmf()), (batch, 1))
        cdf[:, -1] = 1.0
        return trans, cdf
    if rng is None:
        raise ValueError("channel.randomize: needs a random generator (training only)")
    loss = rng.uniform(0.0, cfg.loss, size=batch)
    burst = rng.uniform(1.0, cfg.burst, size=batch)
    delay = rng.integers(0, d + 1, size=batch)
    trans = np.array(
        [
            replace(
                cfg, loss=float(p), burst=max(float(b), p / (1 - p)), randomize=False
            ).transition()
            for p, b in zip(loss, burst, strict=True)
        ]
    ).reshape(batch, 2)
    cdf = (np.arange(d + 1)[None, :] >= delay[:, None]).astype(np.float64)
    return trans, cdf


def _chain_step(
    ch_bad: NDArray[np.bool_], trans: Array, draw: Callable[[], Array]
) -> NDArray[np.bool_]:
    """The loss chain one step on; no uniforms are drawn for a loss-free channel."""
    a, b = trans[:, 0, None], trans[:, 1, None]
    if not ch_bad.any() and np.all(a == 0.0):
        return ch_bad
    u = draw()
    return np.where(ch_bad, u >= b, u < a)


def _link_array(links: Iterable[int] | None, n: int, batch: int) -> NDArray[np.int16]:
    ids = all_links(n) if links is None else tuple(sorted(set(links)))
    if any(not 0 <= i < n * n or i // n == i % n for i in ids):
        raise ValueError("channel: links must be sender * N + receiver with sender != receiver")
    return np.tile(np.asarray(ids, dtype=np.int16), (batch, 1))


def init_channel(
    cfg: ChannelConfig,
    vehicles: PlatoonState,
    key: NDArray[np.uint64],
    rng: np.random.Generator | None = None,
    clock: int = 0,
    links: Iterable[int] | None = None,
    history: int = 0,
) -> ChannelState:
    """The channel at the start of an episode: nothing received yet (held zeros, age
    ``age_max``), the loss chain drawn from its stationary law, and the state parts of
    the first step's messages sent.

    ``vehicles`` fields are ``(B, N)``; ``rng`` is used only with ``cfg.randomize``;
    ``links`` (ids ``sender * N + receiver``, :func:`channel_links`) default to all;
    ``history``: the own past inputs observed (:func:`channel_history`), zeros before the
    episode's first step.
    """
    batch, n = vehicles.acc.shape
    lags = _lags(cfg, history)
    link = _link_array(links, n, batch)
    m = link.shape[1]
    check_memory(  # before the (B, L, ...) arrays below
        f"channel of {batch} episodes with delay {cfg.max_delay}",
        channel_bytes(batch, n, m, lags),
    )
    trans, cdf = _per_episode(cfg, batch, rng)
    key = np.asarray(key, dtype=np.uint64).reshape(batch)
    clk = np.full(batch, clock, dtype=np.int64)
    p_bad = trans[:, 0] / np.maximum(trans[:, 0] + trans[:, 1], 1e-300)
    if np.all(p_bad == 0.0):
        bad = np.zeros((batch, m), dtype=bool)
    else:
        bad = _uniform(key, clk, _S_INIT, link) < p_bad[:, None]
    ch = ChannelState(
        key=key,
        clock=clk,
        trans=trans,
        delay_cdf=cdf,
        link=link,
        bad=bad,
        delays=np.full((batch, lags, m), -1, dtype=np.int8),
        sent=np.zeros((batch, lags, n, 4)),
        held=np.zeros((batch, m, 4)),
        stamp=np.full((batch, m), NEVER, dtype=np.int64),
    )
    return _start_step(ch, vehicles, owned=True)


def _deliver(
    delays: NDArray[np.int8], stamp: NDArray[np.int64], now: NDArray[np.int64]
) -> tuple[NDArray[np.int64], list[tuple[int, NDArray[np.bool_]]]]:
    """Messages arriving at the next step: ``(new stamps, [(lag, replaces (B, M)), ...])``,
    older lags first so the newest arrival wins; a receiver keeps the newer message."""
    out = []
    for lag in range(delays.shape[1] - 1, -1, -1):
        sent_at = now - lag
        newer = (delays[:, lag] == lag + 1) & (sent_at > stamp)
        if newer.any():
            stamp = np.where(newer, sent_at, stamp)
            out.append((lag, newer))
    return stamp, out


def end_step(ch: ChannelState, u: Array, vehicles_next: PlatoonState) -> ChannelState:
    """The channel after step ``k`` with inputs ``u (B, N)``, at the start of step ``k + 1``.

    Commits every sender's ``u_k`` to its step-``k`` message, delivers the messages
    arriving at ``k + 1`` (a receiver keeps the newer of held and arriving), advances
    the loss chain and sends the state parts of step ``k + 1`` (``vehicles_next``).
    """
    now = ch.clock[:, None]
    senders = ch.link[0] // ch.n_vehicles
    sent = ch.sent.copy()
    sent[:, 0, :, _U] = u
    fresh = (ch.delays[:, 0] == 0) & (ch.stamp == now)
    held = ch.held
    if fresh.any():
        held = held.copy()
        held[..., _U] = np.where(fresh, u[:, senders], held[..., _U])
    stamp, arrivals = (
        (ch.stamp, []) if ch.delay_cdf.shape[1] == 1 else _deliver(ch.delays, ch.stamp, now)
    )
    for lag, newer in arrivals:
        held = np.where(newer[..., None], sent[:, lag][:, senders], held)
    delays = np.roll(ch.delays, 1, axis=1)
    sent = np.roll(sent, 1, axis=1)
    clock = ch.clock + 1
    bad = _chain_step(ch.bad, ch.trans, lambda: _uniform(ch.key, clock, _S_CHAIN, ch.link))
    nxt = ch._replace(clock=clock, bad=bad, delays=delays, sent=sent, held=held, stamp=stamp)
    return _start_step(nxt, vehicles_next, owned=True)


def ages(ch: ChannelState, age_max: int) -> NDArray[np.int64]:
    """``(B, M)`` age [steps] of each simulated link's held message, clipped to
    ``0..age_max`` (:meth:`ChannelState.dense` gives ``(B, N, N)``)."""
    return np.clip(ch.clock[:, None] - ch.stamp, 0, age_max)


def observe(
    ch: ChannelState,
    obs: Array,
    columns: list[tuple[int, str]] | tuple[tuple[int, str], ...],
    u: Array,
    vehicle: int,
    age_max: int,
) -> Array:
    """Replace the other vehicles' columns of a channel-free observation ``obs (B, dim)``
    by the values ``vehicle`` holds; ``age`` columns get the clipped ages.

    ``columns`` is the SSDP's layout for ``vehicle`` (own columns are kept); ``u (B, N)``
    holds the step's decided inputs, read for links whose step message has delay 0.
    """
    out = obs.copy()
    i = vehicle
    now = ch.clock
    positions = ch.link_positions()
    for c, (j, q) in enumerate(columns):
        if j == i:
            if is_history(q):  # the own input of h steps back, from the log of sent messages
                h = int(q[3:])
                if h >= ch.sent.shape[1]:
                    raise ValueError(
                        f"channel: the state keeps {ch.sent.shape[1] - 1} past inputs, "
                        f"{q} needs {h}; build it with history={h} (channel_history)"
                    )
                out[:, c] = ch.sent[:, h, i, _U]
            continue
        m = ch.link_index(j, i, positions)
        if q == "age":
            out[:, c] = np.clip(now - ch.stamp[:, m], 0, age_max)
            continue
        qi = MESSAGE_FIELDS.index(q)
        val = ch.held[:, m, qi]
        if qi == _U:
            fresh = (ch.delays[:, 0, m] == 0) & (ch.stamp[:, m] == now)
            val = np.where(fresh, u[:, j], val)
        out[:, c] = val
    return out


def perfect_state(
    cfg: ChannelConfig, vehicles: PlatoonState, links: Iterable[int] | None = None
) -> ChannelState:
    """A perfect channel's state at ``vehicles`` with zero keys (it draws nothing that
    matters), so training under it consumes no random numbers."""
    zeros = np.zeros(vehicles.acc.shape[0], dtype=np.uint64)
    return init_channel(cfg, vehicles, zeros, links=links)


def stationary_state(
    cfg: ChannelConfig,
    vehicles: PlatoonState,
    rng: np.random.Generator,
    sweep: tuple[Array, Array],
    u_range: tuple[float, float],
    age_max: int = 0,
    links: Iterable[int] | None = None,
    history: int = 0,
) -> ChannelState:
    """A channel state drawn consistently with ``cfg`` for sampled start states ``vehicles``.

    The loss chain starts from its stationary law and the channel's losses and delays
    alone (no message values) are run for ``W = max_delay + 1 + age_max`` steps from
    ``rng``: which message each receiver holds, its age (exact up to ``age_max``, the
    clip of the observed ages) and the messages in flight then follow the channel's law.
    The current step's messages carry ``vehicles``' states; every older message held or
    in flight has its ``[e_p, e_v, acc]`` swept uniformly over
    ``sweep = (low (3, N), high (3, N))`` and its ``u`` over ``u_range``, independently
    per link, as the start states themselves are (docs/channel.md §6); so is every
    sender's log of its ``history`` past inputs (:func:`init_channel`).
    """
    batch, n = vehicles.acc.shape
    d_max = cfg.max_delay
    lags = _lags(cfg, history)
    link = _link_array(links, n, batch)
    shape = link.shape
    trans, cdf = _per_episode(cfg, batch, rng)
    steps = d_max + 1 + age_max
    p_bad = trans[:, 0] / np.maximum(trans[:, 0] + trans[:, 1], 1e-300)
    bad = rng.random(shape) < p_bad[:, None] if np.any(p_bad > 0) else np.zeros(shape, dtype=bool)
    stamp = np.full(shape, NEVER, dtype=np.int64)
    delays = np.full((batch, lags, shape[1]), -1, dtype=np.int8)
    for t in range(steps):  # clock t; the start state's step is clock `steps`
        now = np.full((batch, 1), t, dtype=np.int64)
        delays[:, 0] = np.where(
            bad, np.int8(-1), _draw_delay(cdf, lambda: rng.random(shape), shape)
        )
        stamp = np.where(delays[:, 0] == 0, now, stamp)
        if d_max:
            stamp, _ = _deliver(delays, stamp, now)
        delays = np.roll(delays, 1, axis=1)
        bad = _chain_step(bad, trans, lambda: rng.random(shape))
    # older messages: swept per held link and per sender for the lags in flight
    lo, hi = sweep
    senders = link[0] // n
    span = np.concatenate([hi - lo, np.full((1, n), u_range[1] - u_range[0])]).T  # (N, 4)
    low = np.concatenate([lo, np.full((1, n), u_range[0])]).T
    low[0, :2], span[0, :2] = 0.0, 0.0  # the leader's errors are identically zero
    held = low[senders] + span[senders] * rng.random((batch, shape[1], 4))
    sent = low + span * rng.random((batch, lags, n, 4))
    ch = ChannelState(
        key=channel_keys(rng, batch),
        clock=np.full(batch, steps, dtype=np.int64),
        trans=trans,
        delay_cdf=cdf,
        link=link,
        bad=bad,
        delays=delays,
        sent=sent,
        held=held,
        stamp=stamp,
    )
    return _start_step(ch, vehicles, owned=True)
