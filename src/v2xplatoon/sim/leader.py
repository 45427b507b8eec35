"""Leader (or two-vehicle predecessor) input models (docs/model.md §8, docs/leaders.md).

A model draws a whole episode's leader inputs at once, ``(B, K + H)`` [m/s^2], from
an explicit ``numpy.random.Generator``: the same generator state gives the same
inputs for every controller and SSDP (common random numbers). ``H`` is the model's
``preview`` (0 unless :class:`PreviewLeader`): the last ``H`` columns are the inputs the
leader has planned beyond the episode's end, which it broadcasts ahead of time.

Models with memory are pure functions of arrays too: the Gauss-Markov recursion
(:func:`gauss_markov_path`) maps a start value and innovations to inputs, so a
reference can feed it chosen noise. Text specs (``--leader``, ``[leader]``,
``leader=``) are read by :func:`parse_leader`:

* ``iid:std=S`` - i.i.d. clipped Gaussian (the paper's, the default);
* ``gauss-markov:rho=R,std=S`` - ``u[k+1] = clip(R u[k] + sqrt(1 - R^2) S w[k])``;
* ``segments:cycles=udds+hwfet,steps=K`` - windows of drive-cycle leader inputs;
* ``MODEL/preview:H`` (or ``preview:H`` on the default) - the next ``H`` inputs broadcast.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from v2xplatoon.sim.params import PlatoonParams, reject_unknown_keys

__all__ = [
    "LeaderModel",
    "GaussianLeader",
    "GaussMarkovLeader",
    "SegmentsLeader",
    "PreviewLeader",
    "ProfileLeader",
    "LEADER_KINDS",
    "LeaderConfig",
    "TRAIN_CYCLES",
    "TEST_CYCLES",
    "gauss_markov_path",
    "leader_preview",
    "has_memory",
    "leader_spec",
    "make_leader",
    "parse_leader",
]

Array = NDArray[np.float64]

TRAIN_CYCLES = ("udds", "hwfet")
"""Drive cycles ``segments`` trains on by default (urban and highway)."""
TEST_CYCLES = ("us06", "wltc3b")
"""Drive cycles held out for testing (aggressive and mixed): never in a training window."""


@runtime_checkable
class LeaderModel(Protocol):
    """Draws leader control inputs for ``batch`` episodes of ``horizon`` steps."""

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """Return ``(batch, horizon + preview)`` inputs [m/s^2], already clipped to the input
        bounds (``preview`` = 0 unless the model broadcasts a plan, :func:`leader_preview`)."""
        ...


def leader_preview(leader: LeaderModel) -> int:
    """How many planned inputs ``H`` the leader broadcasts ahead (0 for most models)."""
    return int(getattr(leader, "preview", 0))


def has_memory(leader: LeaderModel) -> bool:
    """Whether the leader's next input depends on its past (Gauss-Markov, drive-cycle
    segments); a leader broadcasting a plan is told apart by :func:`leader_preview`."""
    return isinstance(leader, GaussMarkovLeader | SegmentsLeader)


def leader_spec(leader: LeaderModel) -> str:
    """The text spec of ``leader`` (:func:`parse_leader` reads it back); ``repr`` otherwise."""
    spec = getattr(leader, "spec", None)
    return spec() if callable(spec) else repr(leader)


def _check_std(std: float) -> None:
    if not (math.isfinite(std) and std >= 0):
        raise ValueError(f"leader std: must be >= 0 [m/s^2], got {std}")


@dataclass(frozen=True)
class GaussianLeader:
    """I.i.d. Gaussian inputs per step, clipped to ``[u_min, u_max]`` (docs/model.md §8)."""

    mean: float = 0.0
    """Mean of the input [m/s^2]."""
    std: float = 1.0
    """Standard deviation of the input before clipping [m/s^2]; >= 0."""
    u_min: float = -2.6
    """Lower clip [m/s^2]."""
    u_max: float = 2.6
    """Upper clip [m/s^2]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"leader_std: must be >= 0 [m/s^2], got {self.std}")
        if not math.isfinite(self.mean):
            raise ValueError(f"leader_mean: must be finite, got {self.mean}")

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """``(batch, horizon)`` clipped Gaussian inputs."""
        z = rng.standard_normal((batch, horizon))
        return np.clip(self.mean + self.std * z, self.u_min, self.u_max)

    def sample_step(self, rng: np.random.Generator, batch: int) -> NDArray[np.float64]:
        """``(batch,)`` inputs for one step (used when sweeping start states)."""
        return self.sample(rng, batch, 1)[:, 0]

    def spec(self) -> str:
        """``iid:std=S`` (with ``mean=M`` when not 0)."""
        mean = "" if self.mean == 0.0 else f",mean={self.mean:g}"
        return f"iid:std={self.std:g}{mean}"


def gauss_markov_path(
    start: Array, innovations: Array, rho: float, std: float, u_min: float, u_max: float
) -> Array:
    """The Gauss-Markov inputs ``(B, K)`` from ``start (B,)`` and ``innovations (B, K-1)``.

    ``u[0] = clip(start)``, ``u[k+1] = clip(rho u[k] + sqrt(1 - rho^2) std w[k])``: the
    clipped input is the process state, so what a V2X message carries is the whole memory.
    ``start`` is a draw of the stationary law ``N(0, std^2)``; ``innovations`` are ``w``.
    """
    batch, steps = innovations.shape[0], innovations.shape[1] + 1
    out = np.empty((batch, steps))
    out[:, 0] = np.clip(start, u_min, u_max)
    scale = math.sqrt(1.0 - rho * rho) * std
    for k in range(steps - 1):  # the recursion is sequential in k; vectorised over B
        out[:, k + 1] = np.clip(rho * out[:, k] + scale * innovations[:, k], u_min, u_max)
    return out


@dataclass(frozen=True)
class GaussMarkovLeader:
    """First-order Gauss-Markov input, ``u[k+1] = clip(rho u[k] + sqrt(1-rho^2) std w[k])``.

    ``std`` is the stationary standard deviation before clipping and ``rho`` the lag-1
    correlation; the start value is drawn from the stationary law ``N(0, std^2)``, so
    every step has the same law (exactly so while clipping does not bind).
    ``rho = 0`` is the i.i.d. model in law (not in bytes: it draws in another order).
    """

    rho: float = 0.9
    """Lag-1 correlation, ``|rho| < 1``."""
    std: float = 1.0
    """Stationary standard deviation [m/s^2]; >= 0."""
    u_min: float = -2.6
    """Lower clip [m/s^2]."""
    u_max: float = 2.6
    """Upper clip [m/s^2]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rho) and abs(self.rho) < 1):
            raise ValueError(f"leader rho: must satisfy |rho| < 1, got {self.rho}")
        _check_std(self.std)

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """``(batch, horizon)`` inputs: the stationary start, then the recursion."""
        z = rng.standard_normal((batch, horizon))
        return gauss_markov_path(
            self.std * z[:, 0], z[:, 1:], self.rho, self.std, self.u_min, self.u_max
        )

    def spec(self) -> str:
        """``gauss-markov:rho=R,std=S``."""
        return f"gauss-markov:rho={self.rho:g},std={self.std:g}"


@dataclass(frozen=True)
class SegmentsLeader:
    """Random windows of drive-cycle leader inputs (docs/leaders.md §3).

    ``inputs`` holds, per cycle, the leader inputs planned on the platoon's model
    (:func:`~v2xplatoon.sim.profiles.derive_leader_inputs`, as the drive-cycle runs do). An
    episode is made of consecutive windows of ``steps`` inputs; each window starts at a
    position drawn uniformly over every window that fits in one of the cycles (pooled, so a
    longer cycle is drawn more often). Only the listed cycles are ever read.
    """

    cycles: tuple[str, ...]
    """Names of the drive cycles drawn from."""
    inputs: tuple[Array, ...]
    """Per cycle, its planned leader inputs ``(K_c,)`` [m/s^2], clipped."""
    steps: int | None = None
    """Window length [steps]; ``None``: one window of the episode's length."""

    def __post_init__(self) -> None:
        if not self.cycles or len(self.cycles) != len(self.inputs):
            raise ValueError("leader cycles: needs one input array per cycle, at least one")
        if self.steps is not None and not (isinstance(self.steps, int) and self.steps >= 1):
            raise ValueError(f"leader steps: must be an integer >= 1, got {self.steps!r}")

    def window(self, horizon: int) -> int:
        """Window length [steps] for an episode of ``horizon`` steps."""
        steps = horizon if self.steps is None else self.steps
        short = min(int(a.size) for a in self.inputs)
        if steps > short:
            raise ValueError(
                f"leader steps: a window of {steps} steps does not fit in the shortest cycle "
                f"({short} steps); use steps <= {short}"
            )
        return steps

    def windows(
        self, rng: np.random.Generator, count: int, steps: int
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(cycle (count,), start (count,))`` of ``count`` windows of ``steps`` inputs."""
        fits = np.array([a.size - steps + 1 for a in self.inputs])
        flat = rng.integers(0, int(fits.sum()), size=count)
        ends = np.cumsum(fits)
        cycle = np.searchsorted(ends, flat, side="right").astype(np.int64)
        start = (flat - np.concatenate([[0], ends[:-1]])[cycle]).astype(np.int64)
        return cycle, start

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """``(batch, horizon)`` inputs: ``ceil(horizon / steps)`` windows per episode."""
        steps = self.window(horizon)
        per = -(-horizon // steps)
        cycle, start = self.windows(rng, batch * per, steps)
        out = np.empty((batch * per, steps))
        for c, arr in enumerate(self.inputs):  # one fancy-index per cycle, not per window
            rows = np.flatnonzero(cycle == c)
            out[rows] = arr[start[rows, None] + np.arange(steps)]
        return out.reshape(batch, per * steps)[:, :horizon]

    def spec(self) -> str:
        """``segments:cycles=A+B[,steps=K]``."""
        steps = "" if self.steps is None else f",steps={self.steps}"
        return f"segments:cycles={'+'.join(self.cycles)}{steps}"


@dataclass(frozen=True)
class PreviewLeader:
    """``base``'s inputs with the next ``preview`` planned inputs broadcast every step.

    :meth:`sample` draws ``preview`` inputs beyond the episode: at step ``k`` an SSDP's
    ``plan<h>`` column (docs/ssdps.md) reads ``u_0,k+h``.
    """

    base: LeaderModel
    """The model the inputs follow."""
    preview: int = 1
    """How many planned inputs are broadcast, ``H >= 1``."""

    def __post_init__(self) -> None:
        if not (isinstance(self.preview, int) and self.preview >= 1):
            raise ValueError(f"leader preview: H must be an integer >= 1, got {self.preview!r}")
        if leader_preview(self.base):
            raise ValueError("leader preview: the base model already has a preview")

    @property
    def u_min(self) -> float:
        """Lower clip [m/s^2] (the base model's)."""
        return float(getattr(self.base, "u_min", -2.6))

    @property
    def u_max(self) -> float:
        """Upper clip [m/s^2] (the base model's)."""
        return float(getattr(self.base, "u_max", 2.6))

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """``(batch, horizon + preview)``: the base model's inputs of a longer episode."""
        return self.base.sample(rng, batch, horizon + self.preview)

    def spec(self) -> str:
        """``BASE/preview:H``."""
        return f"{leader_spec(self.base)}/preview:{self.preview}"


@dataclass(frozen=True)
class ProfileLeader:
    """A recorded input profile of shape ``(K,)`` (same for all episodes) or ``(B, K)``."""

    profile: NDArray[np.float64]
    """Leader inputs [m/s^2]."""
    u_min: float = -2.6
    u_max: float = 2.6

    def __init__(self, profile: ArrayLike, u_min: float = -2.6, u_max: float = 2.6) -> None:
        arr = np.asarray(profile, dtype=np.float64)
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise ValueError(f"leader profile: needs shape (K,) or (B, K), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("leader profile: entries must be finite")
        object.__setattr__(self, "profile", arr)
        object.__setattr__(self, "u_min", u_min)
        object.__setattr__(self, "u_max", u_max)

    def sample(self, rng: np.random.Generator, batch: int, horizon: int) -> NDArray[np.float64]:
        """The profile broadcast to ``(batch, horizon)``; ``rng`` is unused."""
        arr = self.profile if self.profile.ndim == 2 else self.profile[None, :]
        if arr.shape[1] < horizon:
            raise ValueError(
                f"leader profile: has {arr.shape[1]} steps, the episode needs {horizon}"
            )
        if arr.shape[0] not in (1, batch):
            raise ValueError(f"leader profile: has {arr.shape[0]} episodes, the batch has {batch}")
        return np.clip(np.broadcast_to(arr[:, :horizon], (batch, horizon)), self.u_min, self.u_max)


def make_leader(
    params: PlatoonParams,
    leader_std: float = 1.0,
    leader_mean: float = 0.0,
    profile: ArrayLike | None = None,
) -> LeaderModel:
    """The default Gaussian model, or a :class:`ProfileLeader` when ``profile`` is given."""
    if profile is not None:
        return ProfileLeader(profile, params.u_min, params.u_max)
    return GaussianLeader(leader_mean, leader_std, params.u_min, params.u_max)


LEADER_KINDS: dict[str, tuple[str, ...]] = {
    "iid": ("std", "mean"),
    "gauss-markov": ("rho", "std"),
    "segments": ("cycles", "steps"),
}
"""Model kind -> the parameters its spec accepts (``preview:H`` goes on top of any)."""


def _number(kind: str, key: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"leader {key}: {kind} needs a number, got {text!r}") from None


def _options(kind: str, text: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in filter(None, text.split(",")):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in LEADER_KINDS[kind]:
            raise ValueError(
                f"leader {key or part!r}: {kind} takes {list(LEADER_KINDS[kind])} as KEY=VALUE, "
                f"got {part!r}"
            )
        out[key] = value.strip()
    return out


def _segments(opts: Mapping[str, str], params: PlatoonParams) -> SegmentsLeader:
    from v2xplatoon.sim.profiles import (  # profiles builds on this module's ProfileLeader
        DRIVE_CYCLES,
        derive_leader_inputs,
        drive_cycle,
    )

    names = tuple(filter(None, opts.get("cycles", "+".join(TRAIN_CYCLES)).split("+")))
    unknown = [c for c in names if c not in DRIVE_CYCLES]
    if unknown or not names:
        raise ValueError(
            f"leader cycles: unknown drive cycle(s) {unknown or names}; available: "
            f"{sorted(DRIVE_CYCLES)}, joined with '+'"
        )
    steps = None
    if "steps" in opts:
        value = _number("segments", "steps", opts["steps"])
        if not (value.is_integer() and value >= 1):
            raise ValueError(f"leader steps: must be an integer >= 1, got {opts['steps']!r}")
        steps = int(value)
    inputs = tuple(derive_leader_inputs(drive_cycle(c), params).inputs for c in names)
    return SegmentsLeader(names, inputs, steps)


def parse_leader(text: str, params: PlatoonParams) -> LeaderModel:
    """The leader model of a spec such as ``gauss-markov:rho=0.9,std=1/preview:3``.

    ``KIND:KEY=VALUE,...`` with the kinds and keys of :data:`LEADER_KINDS`, optionally
    followed by ``/preview:H``; a bare ``preview:H`` is the default ``iid`` with a preview.
    Unset parameters default to ``std=1``, ``rho=0.9``, ``cycles=udds+hwfet`` (the
    training cycles) and windows of the episode's length. Errors name the field.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"leader: needs a spec such as 'iid:std=1', got {text!r}")
    body, sep, tail = text.strip().partition("/")
    if not sep and body.startswith("preview:"):
        body, tail, sep = "iid", body, "/"
    kind, _, rest = body.partition(":")
    kind = kind.strip()
    if kind not in LEADER_KINDS:
        raise ValueError(
            f"leader: unknown model {kind!r}; available: {[*LEADER_KINDS, 'preview:H']}"
        )
    opts = _options(kind, rest)
    model: LeaderModel
    if kind == "iid":
        std = _number(kind, "std", opts.get("std", "1"))
        _check_std(std)
        mean = _number(kind, "mean", opts.get("mean", "0"))
        model = GaussianLeader(mean, std, params.u_min, params.u_max)
    elif kind == "gauss-markov":
        rho = _number(kind, "rho", opts.get("rho", "0.9"))
        std = _number(kind, "std", opts.get("std", "1"))
        model = GaussMarkovLeader(rho, std, params.u_min, params.u_max)
    else:
        model = _segments(opts, params)
    if not sep:
        return model
    name, _, horizon = tail.strip().partition(":")
    if name != "preview":
        raise ValueError(f"leader: after '/' only 'preview:H' is allowed, got {tail!r}")
    h = _number("preview", "preview", horizon)
    if not (h.is_integer() and h >= 1):
        raise ValueError(f"leader preview: H must be an integer >= 1, got {horizon!r}")
    return PreviewLeader(model, int(h))


@dataclass(frozen=True)
class LeaderConfig:
    """The leader model of a train config's ``[leader]`` table (docs/leaders.md), as fields.

    Only the fields of the chosen ``model`` may be set (``rho`` for ``gauss-markov``,
    ``cycles`` and ``steps`` for ``segments``, ``mean`` for ``iid``); ``preview`` goes with any.
    """

    model: str = "iid"
    """Model kind: ``iid``, ``gauss-markov`` or ``segments`` (docs/leaders.md §1)."""
    std: float = 1.0
    """Input standard deviation before clipping [m/s^2] (iid, gauss-markov); >= 0."""
    mean: float = 0.0
    """Input mean [m/s^2] (iid)."""
    rho: float = 0.9
    """Lag-1 correlation (gauss-markov), strictly between -1 and 1."""
    cycles: tuple[str, ...] = TRAIN_CYCLES
    """Drive cycles the windows are drawn from (segments)."""
    steps: int | None = None
    """Window length [steps] (segments); unset: the episode's length."""
    preview: int = 0
    """Planned inputs the leader broadcasts, ``H >= 0`` (0: none)."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LeaderConfig:
        """Build from a ``[leader]`` table; unknown keys and keys of another model refused."""
        if not isinstance(data, Mapping):
            raise ValueError(f"leader: needs a table of {[f.name for f in fields(cls)]}")
        reject_unknown_keys(cls, data, "leader")
        kind = data.get("model", "iid")
        if kind not in LEADER_KINDS:
            raise ValueError(
                f"leader.model: unknown model {kind!r}; available: {list(LEADER_KINDS)}"
            )
        extra = sorted(set(data) - {"model", "preview", *LEADER_KINDS[kind]})
        if extra:
            raise ValueError(f"leader.{extra[0]}: not a parameter of model {kind!r}")
        conv = dict(data)
        if "cycles" in conv:
            if isinstance(conv["cycles"], str) or not isinstance(conv["cycles"], list | tuple):
                raise ValueError(f"leader.cycles: needs a list of names, got {conv['cycles']!r}")
            conv["cycles"] = tuple(conv["cycles"])
        preview = conv.get("preview", 0)
        if not (isinstance(preview, int) and preview >= 0):
            raise ValueError(f"leader.preview: H must be an integer >= 0, got {preview!r}")
        return cls(**conv)

    @classmethod
    def of(cls, leader: LeaderModel) -> LeaderConfig:
        """The table of a model :func:`parse_leader` built (``--leader`` text -> ``[leader]``)."""
        preview = 0
        if isinstance(leader, PreviewLeader):
            leader, preview = leader.base, leader.preview
        if isinstance(leader, GaussianLeader):
            return cls("iid", std=leader.std, mean=leader.mean, preview=preview)
        if isinstance(leader, GaussMarkovLeader):
            return cls("gauss-markov", std=leader.std, rho=leader.rho, preview=preview)
        if isinstance(leader, SegmentsLeader):
            return cls("segments", cycles=leader.cycles, steps=leader.steps, preview=preview)
        raise TypeError(f"leader: no [leader] table for {leader!r}")

    def to_dict(self) -> dict[str, Any]:
        """The ``[leader]`` table: ``model``, that model's parameters and a non-zero
        ``preview`` (JSON/TOML-ready; :meth:`from_dict` reads it back)."""
        out: dict[str, Any] = {"model": self.model}
        for key in LEADER_KINDS[self.model]:
            value = getattr(self, key)
            if value is not None:
                out[key] = list(value) if key == "cycles" else value
        if self.preview:
            out["preview"] = self.preview
        return out

    def spec(self) -> str:
        """The :func:`parse_leader` text of this table."""
        keys = {"iid": ("std", "mean"), "gauss-markov": ("rho", "std"), "segments": ("cycles",)}
        parts = []
        for key in keys.get(self.model, ()):
            value = getattr(self, key)
            parts.append(f"{key}={'+'.join(value) if key == 'cycles' else format(value, 'g')}")
        if self.model == "segments" and self.steps is not None:
            parts.append(f"steps={self.steps}")
        text = f"{self.model}:{','.join(parts)}"
        return f"{text}/preview:{self.preview}" if self.preview else text

    def build(self, params: PlatoonParams) -> LeaderModel:
        """The leader model on ``params`` (errors name the ``leader.*`` field)."""
        return parse_leader(self.spec(), params)
