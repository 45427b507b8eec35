"""Leader speed profiles: drive cycles, standard manoeuvres and the leader inputs that follow them.

A :class:`SpeedProfile` is a speed trace ``v(t)`` [m/s] sampled at increasing times [s]
(docs/driving.md §1). Four drive cycles ship with the package (``us06``, ``udds``,
``hwfet``, ``wltc3b``; package data, provenance in ``data/cycles/README.md``), four
manoeuvres are generated (``sine``, ``step``, ``brake``, ``stop-and-go``), and any CSV
file with the same two columns can be read with :func:`load_speed_csv`.

The paper's leader is driven through the same first-order driveline as every vehicle
(eq4, eq15/eq16), so a speed trace is not an input. :func:`derive_leader_inputs`
turns a profile into the leader's input sequence ``u_0[k]`` (docs/driving.md §2):

1. resample to the simulator's step ``T`` by linear interpolation;
2. smooth with a centred moving average of ``smoothing`` seconds (removes the
   acceleration jumps at the 1 Hz samples, which the lag inversion would amplify);
3. plan the leader offline on its own model (the leader's motion does not depend on
   the followers): at each step choose the input that makes the next acceleration
   equal the reference acceleration (inverse of the Euler step of eq4) plus a speed
   feedback ``(v_ref - v) / speed_time_constant`` that recovers from clipping;
4. clip to ``[u_min, u_max]`` (eq44); :class:`LeaderDrive` reports how much was clipped
   and how far the leader's speed then departs from the cycle.

The inputs are then an ordinary :class:`~v2xplatoon.sim.leader.ProfileLeader`, the same
for every controller, and :func:`profile_params` sets the episode length ``K`` and the
initial speed from the profile.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from v2xplatoon.sim.leader import ProfileLeader
from v2xplatoon.sim.params import PlatoonParams

__all__ = [
    "DRIVE_CYCLES",
    "MANOEUVRES",
    "PROFILE_NAMES",
    "SpeedProfile",
    "LeaderDrive",
    "load_speed_csv",
    "drive_cycle",
    "get_profile",
    "resample",
    "smooth",
    "derive_leader_inputs",
    "profile_params",
    "leader_drive",
    "PROFILE_STANDSTILL",
]

Array = NDArray[np.float64]

KMH = 1.0 / 3.6
"""One km/h in m/s."""

PROFILE_STANDSTILL = "hold"
"""``standstill_mode`` of episodes on a profile (docs/model.md §5): manoeuvres and cycles
stop the platoon, and the paper's linear model would let the cars roll backwards."""

DRIVE_CYCLES: dict[str, str] = {
    "us06": "EPA US06 supplemental FTP (aggressive, up to 129 km/h and 3.8 m/s^2), 600 s",
    "udds": "EPA urban dynamometer driving schedule (FTP-72, city), 1369 s",
    "hwfet": "EPA highway fuel economy test, 765 s",
    "wltc3b": "WLTC class 3b (UN GTR No. 15), low/medium/high/extra-high phases, 1800 s",
}
"""Vendored drive cycles: name -> description (``data/cycles/<name>.csv``, 1 Hz)."""

PROFILE_COLUMNS = ("time_s", "speed_mps")
"""The header a speed-trace CSV file starts with (docs/driving.md §1)."""


@dataclass(frozen=True)
class SpeedProfile:
    """A leader speed trace."""

    name: str
    """Label used in tables and figures."""
    time: Array
    """Sample times ``(M,)`` [s], strictly increasing, starting at 0."""
    speed: Array
    """Speed at those times ``(M,)`` [m/s], finite and >= 0."""
    source: str = ""
    """Where the trace comes from (file, generator)."""

    def __post_init__(self) -> None:
        t = np.asarray(self.time, dtype=np.float64)
        v = np.asarray(self.speed, dtype=np.float64)
        where = f"speed profile {self.name!r}"
        if t.ndim != 1 or v.shape != t.shape or t.size < 2:
            raise ValueError(
                f"{where}: needs >= 2 samples of (time, speed), got {t.shape}, {v.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError(f"{where}: times and speeds must be finite")
        if t[0] != 0.0:
            raise ValueError(f"{where}: the first time must be 0 s, got {t[0]}")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{where}: times must be strictly increasing")
        if np.any(v < 0):
            raise ValueError(f"{where}: speeds must be >= 0 m/s (min {v.min()})")
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "speed", v)

    @property
    def duration(self) -> float:
        """Length of the trace [s]."""
        return float(self.time[-1])


def load_speed_csv(path: str | Path, name: str | None = None) -> SpeedProfile:
    """Read a speed trace from a CSV file with the header ``time_s,speed_mps`` and those two
    columns: time [s], speed [m/s].

    Extra columns after the two are ignored. ``ValueError`` names the file and the
    offending line (a file that is not UTF-8 text, another header, a row that is not numbers).
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"leader profile: {p} is not a file")
    times: list[float] = []
    speeds: list[float] = []
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"leader profile {p}: not a UTF-8 text CSV file (byte {exc.start}); needs a "
            f"header line {','.join(PROFILE_COLUMNS)!r} and rows of numbers"
        ) from None
    with io.StringIO(text, newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if header is None or [c.strip() for c in header[:2]] != list(PROFILE_COLUMNS):
            got = "nothing" if header is None else repr(",".join(header))
            raise ValueError(
                f"leader profile {p}: needs a header line {','.join(PROFILE_COLUMNS)!r} "
                f"(time [s], speed [m/s]), got {got}"
            )
        for line, row in enumerate(rows, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) < 2:
                raise ValueError(
                    f"leader profile {p}, line {line}: needs time and speed, got {row}"
                )
            try:
                times.append(float(row[0]))
                speeds.append(float(row[1]))
            except ValueError:
                raise ValueError(
                    f"leader profile {p}, line {line}: not numbers: {row[:2]}"
                ) from None
    try:
        return SpeedProfile(name or p.stem, np.array(times), np.array(speeds), source=str(p))
    except ValueError as exc:
        raise ValueError(f"leader profile {p}: {exc}") from None


def drive_cycle(name: str) -> SpeedProfile:
    """One of the vendored :data:`DRIVE_CYCLES` (1 Hz)."""
    if name not in DRIVE_CYCLES:
        raise ValueError(f"drive cycle: unknown {name!r}; available: {sorted(DRIVE_CYCLES)}")
    ref = resources.files("v2xplatoon").joinpath("data", "cycles", f"{name}.csv")
    with resources.as_file(ref) as path:
        prof = load_speed_csv(path, name)
    return SpeedProfile(name, prof.time, prof.speed, source=f"v2xplatoon/data/cycles/{name}.csv")


def _trace(
    name: str, pieces: list[tuple[float, float]], v0: float, dt: float = 0.1
) -> SpeedProfile:
    """A trace from ``v0`` through ``(duration [s], acceleration [m/s^2])`` pieces, the speed
    kept within ``[0, v0]`` (so a ramp of rounded length ends exactly at 0 or ``v0``)."""
    t, v = [0.0], [v0]
    for duration, acc in pieces:
        n = max(1, round(duration / dt))
        for _ in range(n):
            t.append(t[-1] + dt)
            v.append(min(max(0.0, v[-1] + acc * dt), v0))
    return SpeedProfile(name, np.round(np.array(t), 9), np.array(v), source="generated")


def sine_manoeuvre(
    v0: float = 20.0, amplitude: float = 10 * KMH, freq: float = 0.2, duration: float = 60.0
) -> SpeedProfile:
    """``v0 + amplitude sin(2 pi f t)`` after 5 s at ``v0``; default 72 +- 10 km/h at 0.2 Hz.

    The peak acceleration ``2 pi f amplitude`` is 3.49 m/s^2 by default, beyond the
    2.6 m/s^2 input bound: the derived leader input clips (docs/driving.md §2).
    """
    t = np.round(np.arange(0.0, duration + 1e-9, 0.1), 9)
    v = v0 + amplitude * np.sin(2 * np.pi * freq * np.maximum(t - 5.0, 0.0))
    return SpeedProfile("sine", t, v, source="generated")


def step_manoeuvre(v0: float = 20.0, v1: float = 25.0, duration: float = 60.0) -> SpeedProfile:
    """A speed step ``v0 -> v1`` [m/s] at t = 10 s; the leader ramps at the input bound."""
    t = np.round(np.arange(0.0, duration + 1e-9, 0.1), 9)
    return SpeedProfile("step", t, np.where(t < 10.0, v0, v1), source="generated")


def brake_manoeuvre(v0: float = 20.0, bound: float = 2.6) -> SpeedProfile:
    """Cruise 10 s at ``v0``, brake at ``-bound`` to standstill, stand 10 s, accelerate at
    ``+bound`` back to ``v0``, cruise 20 s (default 20 m/s, the +-2.6 m/s^2 input bound)."""
    ramp = v0 / bound
    return _trace(
        "brake", [(10.0, 0.0), (ramp, -bound), (10.0, 0.0), (ramp, bound), (20.0, 0.0)], v0
    )


def stop_and_go(v0: float = 15.0, acc: float = 2.0, cycles: int = 3) -> SpeedProfile:
    """``cycles`` x (decelerate at ``acc`` to 0, stand 5 s, accelerate at ``acc`` to ``v0``,
    cruise 10 s) after 5 s at ``v0``; default 15 m/s, 2 m/s^2, three stops."""
    ramp = v0 / acc
    pieces = [(5.0, 0.0)] + [(ramp, -acc), (5.0, 0.0), (ramp, acc), (10.0, 0.0)] * cycles
    return _trace("stop-and-go", pieces, v0)


MANOEUVRES: dict[str, tuple[Callable[[], SpeedProfile], str]] = {
    "sine": (sine_manoeuvre, "72 km/h +- 10 km/h at 0.2 Hz (peak 3.5 m/s^2: clipped), 60 s"),
    "step": (step_manoeuvre, "speed step 20 -> 25 m/s at 10 s, 60 s"),
    "brake": (brake_manoeuvre, "20 m/s, brake at -2.6 m/s^2 to standstill, 10 s stop, back"),
    "stop-and-go": (stop_and_go, "15 m/s, three stops at 2 m/s^2 with 5 s standing"),
}
"""Generated manoeuvres: name -> (factory, description)."""

PROFILE_NAMES = (*DRIVE_CYCLES, *MANOEUVRES)
"""Every built-in profile name, drive cycles first."""


def get_profile(name_or_file: str | Path) -> SpeedProfile:
    """A built-in profile by name, or a CSV file (time [s], speed [m/s]) by path.

    ``ValueError`` lists the names when ``name_or_file`` is neither.
    """
    key = str(name_or_file)
    if key in DRIVE_CYCLES:
        return drive_cycle(key)
    if key in MANOEUVRES:
        return MANOEUVRES[key][0]()
    if key.lower().endswith(".csv") or Path(key).is_file():
        return load_speed_csv(key)
    raise ValueError(
        f"leader profile: unknown profile {key!r}; available: {list(PROFILE_NAMES)} "
        "or a CSV file with columns time [s], speed [m/s]"
    )


def resample(profile: SpeedProfile, dt: float) -> Array:
    """Speed at ``t = k dt``, ``k = 0..K`` with ``K = round(duration / dt)``: ``(K+1,)`` [m/s]
    (linear interpolation)."""
    steps = round(profile.duration / dt)
    return np.interp(np.arange(steps + 1) * dt, profile.time, profile.speed)


def smooth(speed: ArrayLike, window: int) -> Array:
    """Centred moving average over ``window`` samples (odd; ends padded with the end values)."""
    v = np.asarray(speed, dtype=np.float64)
    if window <= 1:
        return v.copy()
    half = window // 2
    padded = np.concatenate([np.full(half, v[0]), v, np.full(half, v[-1])])
    kernel = np.full(2 * half + 1, 1.0 / (2 * half + 1))
    return np.convolve(padded, kernel, mode="valid")


@dataclass(frozen=True)
class LeaderDrive:
    """A profile turned into leader inputs on a given model (docs/driving.md §2)."""

    name: str
    dt: float
    """Step T [s]."""
    reference: Array
    """Resampled (unsmoothed) profile speed ``(K+1,)`` [m/s]."""
    inputs: Array
    """Leader inputs ``(K,)`` [m/s^2], clipped to the input bounds."""
    raw_inputs: Array
    """The same before clipping ``(K,)`` [m/s^2]."""
    speed: Array
    """The leader's planned speed ``(K+1,)`` [m/s]: exactly what the simulator's leader drives."""
    acc: Array
    """The leader's planned acceleration ``(K+1,)`` [m/s^2]."""
    u_min: float
    u_max: float

    @property
    def horizon(self) -> int:
        """Decisions K of the episode."""
        return int(self.inputs.shape[0])

    @property
    def clipped_fraction(self) -> float:
        """Fraction of steps whose input was clipped."""
        raw = self.raw_inputs
        return float(np.mean((raw < self.u_min) | (raw > self.u_max)))

    @property
    def clipped_amount(self) -> float:
        """Integral of the clipped-off input, ``T sum |raw - clipped|`` [m/s]."""
        return float(self.dt * np.abs(self.raw_inputs - self.inputs).sum())

    def tracking(self) -> dict[str, float]:
        """How the leader follows the profile: speed error RMS/max [m/s], final distance
        error [m], clipped fraction, clipped amount [m/s], peak raw input [m/s^2]."""
        err = self.speed - self.reference
        dist = self.dt * (np.cumsum(self.speed) - np.cumsum(self.reference))
        return {
            "speed_error_rms": float(np.sqrt(np.mean(err**2))),
            "speed_error_max": float(np.abs(err).max()),
            "distance_error_end": float(dist[-1]),
            "clipped_fraction": self.clipped_fraction,
            "clipped_amount": self.clipped_amount,
            "raw_input_peak": float(np.abs(self.raw_inputs).max()),
            "min_speed": float(self.speed.min()),
        }

    def leader(self) -> ProfileLeader:
        """The inputs as a :class:`~v2xplatoon.sim.leader.ProfileLeader`."""
        return ProfileLeader(self.inputs, self.u_min, self.u_max)


def derive_leader_inputs(
    profile: SpeedProfile,
    params: PlatoonParams,
    smoothing: float = 1.0,
    speed_time_constant: float = 1.0,
) -> LeaderDrive:
    """The leader inputs that make the leader of ``params`` drive ``profile`` (module docstring).

    Parameters
    ----------
    profile : the speed trace.
    params : the platoon (``dt``, the leader's ``driveline_tau[0]``, bounds, ``leader_acc0``).
    smoothing : moving-average window [s] applied to the resampled speed; 0 = none.
    speed_time_constant : time constant [s] of the speed feedback that brings the leader
        back to the profile after clipping; > 0.

    Returns
    -------
    LeaderDrive with ``K = round(duration / T)`` inputs. The planned speed starts at the
    profile's first speed and uses the simulator's own update (eq3, eq4, eq43, eq44),
    so it equals the simulated leader's speed.
    """
    if not (math.isfinite(speed_time_constant) and speed_time_constant > 0):
        raise ValueError(f"speed_time_constant: must be > 0 [s], got {speed_time_constant}")
    if not (math.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing: must be >= 0 [s], got {smoothing}")
    dt, tau = params.dt, params.driveline_tau[0]
    ref = resample(profile, dt)
    steps = ref.size - 1
    window = 2 * round(smoothing / dt / 2) + 1
    target = smooth(ref, window)
    # reference acceleration, acc_ref[k] = (v[k+1] - v[k]) / T (eq3), and 0 after the end
    acc_ref = np.append(np.diff(target) / dt, 0.0)
    speed = np.empty(steps + 1)
    acc = np.empty(steps + 1)
    raw = np.empty(steps)
    speed[0], acc[0] = ref[0], params.leader_acc0
    gain = 1.0 / speed_time_constant
    for k in range(steps):
        speed_next = speed[k] + dt * acc[k]  # eq3: known at step k
        want = acc_ref[k + 1] + gain * (target[k + 1] - speed_next)
        raw[k] = acc[k] + (tau / dt) * (want - acc[k])  # inverts the Euler step of eq4
        u = min(max(raw[k], params.u_min), params.u_max)  # eq44
        acc[k + 1] = min(max(acc[k] + (dt / tau) * (u - acc[k]), params.acc_min), params.acc_max)
        speed[k + 1] = speed_next
    inputs = np.clip(raw, params.u_min, params.u_max)
    return LeaderDrive(profile.name, dt, ref, inputs, raw, speed, acc, params.u_min, params.u_max)


def profile_params(
    params: PlatoonParams,
    drive: LeaderDrive,
    at_rest: bool = True,
    standstill_mode: str | None = PROFILE_STANDSTILL,
) -> PlatoonParams:
    """``params`` with the episode of ``drive``: ``horizon = K``, ``initial_speed`` = the
    profile's first speed and, when ``at_rest``, every follower starting in formation
    (``initial_error = [0, 0, 0]``: desired gap, predecessor's speed, no acceleration).
    ``standstill_mode`` (default :data:`PROFILE_STANDSTILL`, ``"hold"``: cars stopping in a
    manoeuvre do not roll backwards; ``None``: ``params``' own) is set too.

    With ``at_rest=False`` the scenario's initial errors are kept (docs/driving.md §3: the
    paper's platoon errors ``[1.5, -1, 0]`` at a standstill start make every follower roll
    towards its predecessor at 1..5 m/s).
    """
    if not math.isclose(drive.dt, params.dt):
        raise ValueError(f"leader profile: derived for T = {drive.dt} s, params have {params.dt}")
    changes: dict[str, object] = {
        "horizon": drive.horizon,
        "initial_speed": float(drive.speed[0]),
        "leader_acc0": float(drive.acc[0]),
    }
    if at_rest:
        changes["initial_error"] = (0.0, 0.0, 0.0)
    if standstill_mode is not None:
        changes["standstill_mode"] = standstill_mode
    return params.replace(**changes)


def leader_drive(
    name_or_file: str | Path,
    params: PlatoonParams,
    at_rest: bool = True,
    standstill_mode: str | None = PROFILE_STANDSTILL,
) -> tuple[PlatoonParams, LeaderDrive]:
    """Profile by name or file -> ``(episode params, LeaderDrive)``; the one call the CLI,
    the envs and the experiment make (``standstill_mode``: :func:`profile_params`)."""
    drive = derive_leader_inputs(get_profile(name_or_file), params)
    return profile_params(params, drive, at_rest, standstill_mode), drive
