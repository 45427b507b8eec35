"""``v2xplatoon reproduce emergency-braking``: the whole platoon in emergency stops, with and
without the safety filter (docs/emergency-braking.md).

The campaign is a grid, every cell one batched roll-out of the five followers:

* **scenarios** (:class:`BrakeScenario`): the leader cruises, brakes at a level down to
  ``u_min`` from a speed to standstill and stands (``brake-v20-a2.6``), or brakes, stands
  and drives off again (``stop-go-v20-a2.6``); built on
  :func:`~v2xplatoon.sim.profiles.brake_manoeuvre` and driven by the leader's derived
  inputs (docs/driving.md §2);
* **platoons** (:data:`PLATOONS`): the paper's and :func:`wide_lag_platoon`, both with
  ``standstill_mode = "hold"`` (a stopped vehicle stays stopped);
* **channels** (:data:`CHANNELS`): perfect, and 200 ms delay with 1-s loss bursts;
* **controllers**: FH-DDPG (the P4 policies of vehicles 1-5 of a ``reproduce platoon``
  folder, deployed as actor ``k*`` as in ``reproduce drive-cycles``; one platoon per
  training seed), stationary LQR, MPC (H = 20), CACC; each without and with the safety
  filter (``--safety`` text, default :data:`DEFAULT_SAFETY`).

It also measures the cost of safety: the return with the filter against without, paired,
on the training runs' own Gaussian test episodes and on the drive cycles.

Files: ``campaign.csv`` (one row per run), ``campaign_summary.csv`` (per platoon,
scenario, channel, controller and filter), ``campaign_totals.csv``, ``scenarios.csv``,
``safety_cost_gaussian.csv``, ``safety_cost_cycles.csv``, ``k_selection.csv``,
``series_worst.csv`` and ``fig_worst.png`` (the worst run, with and without the filter),
``emergency_braking.md``, ``emergency_braking.json``, ``timings.json``. The text is
:mod:`v2xplatoon.experiments.emergency_braking_render`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.deploy import RecedingActor, platoon_controllers
from v2xplatoon.experiments.common import one_torch_thread
from v2xplatoon.experiments.drive_cycles import (
    DRIVE_PRESETS,
    choose_k_star,
    platoon_policies,
    relative_to,
    truncate_profile,
)
from v2xplatoon.experiments.emergency_braking_metrics import braking_metrics
from v2xplatoon.experiments.emergency_braking_render import (
    CAMPAIGN_COLUMNS,
    COST_CYCLE_COLUMNS,
    COST_GAUSSIAN_COLUMNS,
    SERIES_COLUMNS,
    SUMMARY_COLUMNS,
    campaign_summary,
    emergency_braking_markdown,
    fig_worst,
    worst_run,
)
from v2xplatoon.experiments.reaction_bound import reaction_bound
from v2xplatoon.io import atomic_write_json, atomic_write_text, read_json, read_rows, write_csv
from v2xplatoon.runs.progress import bar
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.sim import dynamics
from v2xplatoon.sim.channel import ChannelConfig, parse_channel
from v2xplatoon.sim.dynamics import PlatoonState
from v2xplatoon.sim.evaluation import channel_start
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.metrics import diverged, gap_series
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.profiles import (
    PROFILE_NAMES,
    LeaderDrive,
    SpeedProfile,
    brake_manoeuvre,
    derive_leader_inputs,
    get_profile,
    profile_params,
)
from v2xplatoon.sim.rollout import Controller, Trajectory, rollout
from v2xplatoon.sim.state import SimState
from v2xplatoon.stats import paired_difference

__all__ = [
    "EB_PRESETS",
    "DEFAULT_SAFETY",
    "WIDE_LAG_TAU",
    "PLATOONS",
    "CHANNELS",
    "BrakeScenario",
    "scenarios",
    "wide_lag_platoon",
    "EpisodeBatch",
    "stack_drives",
    "platoon_drives",
    "campaign_start",
    "FILTERS",
    "reaction_bounds",
    "run_campaign",
    "gaussian_cost",
    "cycles_cost",
    "worst_series",
    "campaign_files",
    "reproduce_emergency_braking",
    "write_markdown",
]

EB_PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "speeds": [20.0],
        "levels": [-2.6],
        "stop_and_go": [[20.0, -2.6]],
        "channel_episodes": 2,
        "cycle_seconds": 60.0,
        "drive": "smoke",
    },
    "quick": {
        "speeds": [10.0, 20.0, 30.0],
        "levels": [-1.0, -2.0, -2.6],
        "stop_and_go": [[20.0, -2.6]],
        "channel_episodes": 10,
        "cycle_seconds": 300.0,
        "drive": "quick",
    },
}
"""Settings of the campaign: the leader brakes at every ``levels`` [m/s^2] from every
``speeds`` [m/s], plus a stop-and-go per ``[speed, level]``; ``channel_episodes`` runs
per scenario under the lossy channel (its losses differ per run; the perfect channel has
one run); ``cycle_seconds``: the cost of safety on the drive cycles is measured on the
first that many seconds of every profile (``None``: whole; the manoeuvres last 60 s);
``drive``: the ``reproduce drive-cycles`` preset whose k* selection is used (the FH-DDPG
training settings are the platoon preset's)."""

WIDE_LAG_TAU = (0.45, 0.9, 0.1, 0.7, 0.15, 0.6)
"""[s] Driveline lags of the wide-lag platoon: the paper's leader, then followers that
alternate heavy (0.6-0.9 s, a loaded truck or bus) and light (0.1-0.15 s) drivelines,
spread over 0.1-0.9 s instead of the paper's 0.1-0.5 s (Table 5). A slow follower behind a
quick predecessor is the hard case of a stop."""

DEFAULT_SAFETY = "cbf:latch=on"
"""The filter the campaign compares by default: the latched filter (docs/safety.md §2.4),
which, after its grace, holds every follower to the full-braking proof (the hardest
braking the model allows, the guarantee of §2.2) from the first step its certificate
holds; its ``grace`` was chosen on the validation seed (docs/safety.md §4). The leader
here brakes at up to ``u_min`` (docs/emergency-braking.md §3)."""

STAND_SECONDS = 10.0
"""[s] How long the leader stands after an emergency stop (the end of the episode)."""

CHANNELS: dict[str, str | None] = {"perfect": None, "lossy": "delay=2,loss=0.2,burst=10"}
"""The campaign's channels (docs/channel.md syntax): none, and 200 ms delay with 20 % of
the messages lost in bursts of 10 (1 s) on average."""


def wide_lag_platoon(base: PlatoonParams) -> PlatoonParams:
    """``base`` (the paper's platoon) with the lags :data:`WIDE_LAG_TAU`, named
    ``platoon-wide-lag``. Learned policies trained on the paper's lags run outside their
    training distribution on it; the model-based references are recomputed for it."""
    return base.replace(driveline_tau=WIDE_LAG_TAU, name="platoon-wide-lag")


PLATOONS: dict[str, Callable[[PlatoonParams], PlatoonParams]] = {
    "paper": lambda base: base,
    "wide-lag": wide_lag_platoon,
}
"""Platoon name -> how it is made from the training runs' (the paper's) platoon."""


@dataclass(frozen=True)
class BrakeScenario:
    """What the leader does: cruise 10 s at ``speed``, brake at ``level`` to standstill,
    stand, and then either end (:data:`STAND_SECONDS` later) or, with ``restart``, drive off
    at ``-level`` back to ``speed`` and cruise 20 s (:func:`brake_manoeuvre`)."""

    speed: float
    """Initial speed [m/s]; > 0."""
    level: float
    """Braking level [m/s^2]; < 0 and >= the platoon's ``u_min``."""
    restart: bool = False

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speeds: must be > 0 [m/s], got {self.speed}")
        if not self.level < 0:
            raise ValueError(f"levels: must be < 0 [m/s^2], got {self.level}")

    @property
    def name(self) -> str:
        """Table label, e.g. ``brake-v20-a2.6`` or ``stop-go-v20-a2.6``."""
        kind = "stop-go" if self.restart else "brake"
        return f"{kind}-v{self.speed:g}-a{-self.level:g}"

    def profile(self) -> SpeedProfile:
        """The leader's speed trace."""
        full = brake_manoeuvre(self.speed, -self.level)
        prof = SpeedProfile(self.name, full.time, full.speed, source=full.source)
        if self.restart:
            return prof
        return truncate_profile(prof, 10.0 + self.speed / -self.level + STAND_SECONDS)


def scenarios(settings: Mapping[str, Any], u_min: float) -> list[BrakeScenario]:
    """The scenarios of a preset, emergency stops first (speed-major), then stop-and-go."""
    out = [BrakeScenario(v, a) for v in settings["speeds"] for a in settings["levels"]]
    out += [BrakeScenario(v, a, restart=True) for v, a in settings["stop_and_go"]]
    for sc in out:
        if sc.level < u_min:
            raise ValueError(f"levels: {sc.level} m/s^2 is below u_min = {u_min} m/s^2")
    return out


@dataclass(frozen=True)
class EpisodeBatch:
    """Episodes of unequal length stacked for one roll-out (padded with zero leader input)."""

    params: PlatoonParams
    """The platoon with ``horizon`` = the longest episode."""
    inputs: np.ndarray
    """Leader inputs ``(B, K)`` [m/s^2]."""
    initial: PlatoonState
    """Start state, fields ``(B, N)``: every row in formation at its profile's speed."""
    lengths: np.ndarray
    """Own length of every episode ``(B,)`` [steps]."""
    drive: np.ndarray
    """Index of the drive of every row ``(B,)``."""
    episode: np.ndarray
    """Repeat index of every row ``(B,)`` (the channel run)."""


def stack_drives(
    params: PlatoonParams, drives: Sequence[LeaderDrive], repeats: int
) -> EpisodeBatch:
    """Every drive ``repeats`` times (drive-major), padded to the longest.

    After its own end a row's leader gets input 0: standing, or cruising on (the
    profiles end at constant speed), which the metrics ignore (they stop at ``lengths``).
    """
    horizon = max(d.horizon for d in drives)
    inputs, parts, lengths = [], [], []
    for d in drives:
        p = profile_params(params, d)
        parts.append(dynamics.initial_state(p, repeats))
        row = np.zeros(horizon)
        row[: d.horizon] = d.inputs
        inputs += [row] * repeats
        lengths += [d.horizon] * repeats
    initial = PlatoonState(*(np.concatenate(f, axis=0) for f in zip(*parts, strict=True)))
    return EpisodeBatch(
        params.replace(horizon=horizon),
        np.array(inputs),
        initial,
        np.array(lengths),
        np.repeat(np.arange(len(drives)), repeats),
        np.tile(np.arange(repeats), len(drives)),
    )


def campaign_start(
    batch: EpisodeBatch,
    controllers: Mapping[int, Controller],
    channel: ChannelConfig | None,
    seed: int,
) -> SimState:
    """The start state of ``batch`` (in formation), with ``channel``'s state drawn from the
    keys of test set ``seed`` for the links ``controllers`` read (``None``: no channel)."""
    if channel is None:
        return SimState(batch.initial)
    episodes = batch.inputs.shape[0]
    return channel_start(batch.params, controllers, channel, episodes, seed, batch.initial)


def _rollout(
    batch: EpisodeBatch,
    controllers: Mapping[int, Controller],
    channel: ChannelConfig | None,
    seed: int,
    safety: Any,
) -> Trajectory:
    initial = campaign_start(batch, controllers, channel, seed)
    if safety is None:
        return rollout(batch.params, controllers, batch.inputs, initial)
    return rollout(batch.params, controllers, batch.inputs, initial, safety=safety)


def _controller_runs(
    params: PlatoonParams, fh: Mapping[int, Mapping[int, Any]], k_star: int | None
) -> list[tuple[str, int | str, dict[int, Controller]]]:
    """``(name, seed, controllers)`` for long episodes: FH-DDPG (actor k*) per seed, then
    stationary LQR, MPC (H = 20) and CACC built for ``params``."""
    runs: list[tuple[str, int | str, dict[int, Controller]]] = []
    if k_star is not None:
        runs += [
            ("FH-DDPG", s, {j: RecedingActor(pol, k_star) for j, pol in pols.items()})
            for s, pols in fh.items()
        ]
    runs += [
        ("LQR", "-", platoon_controllers("lqr", params)),
        ("MPC", "-", platoon_controllers("mpc", params, context={"mpc_horizon": 20})),
        ("CACC", "-", platoon_controllers("cacc", params)),
    ]
    return runs


FILTERS = ("off", "on")
"""The two settings of every cell: without and with the safety filter."""


def _campaign_cells(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    k_star: int,
    settings: Mapping[str, Any],
) -> Iterator[tuple[str, str, ChannelConfig | None, EpisodeBatch, list[Any], int]]:
    for pname, p, sc, drives in platoon_drives(base, settings):
        # built for the padded length: MPC truncates its horizon at the episode's end
        runs = _controller_runs(stack_drives(p, drives, 1).params, fh, k_star)
        for cname, text in CHANNELS.items():
            cfg = parse_channel(text)
            reps = 1 if cfg is None else int(settings["channel_episodes"])
            yield pname, cname, cfg, stack_drives(p, drives, reps), runs, len(sc)


def platoon_drives(
    base: PlatoonParams, settings: Mapping[str, Any]
) -> Iterator[tuple[str, PlatoonParams, list[BrakeScenario], list[LeaderDrive]]]:
    """``(platoon name, its params under hold, scenarios, their leader drives)``."""
    sc = scenarios(settings, base.u_min)
    for pname, make in PLATOONS.items():
        p = make(base).replace(standstill_mode="hold")
        yield pname, p, sc, [derive_leader_inputs(s.profile(), p) for s in sc]


def reaction_bounds(base: PlatoonParams, settings: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per platoon and scenario: each follower's smallest gap [m] when every
    follower brakes at ``u_min`` from the leader's first braking step on, from formation
    (:func:`~v2xplatoon.experiments.reaction_bound.reaction_bound`; docs/emergency-braking.md
    §8): ``min_gap``, the follower it belongs to, ``min_room`` (the smallest sum of the
    gaps ahead of a follower) and ``gap_1..gap_F``."""
    rows: list[dict[str, Any]] = []
    for pname, p, sc, drives in platoon_drives(base, settings):
        batch = stack_drives(p, drives, 1)
        bound = reaction_bound(batch.params, batch.inputs, batch.initial, batch.lengths)
        for scenario, g, room in zip(sc, bound.gap, bound.room, strict=True):
            rows.append(
                {
                    "platoon": pname,
                    "scenario": scenario.name,
                    "min_gap": float(g.min()),
                    "worst_follower": int(g.argmin()) + 1,
                    "min_room": float(room.min()),
                    **{f"gap_{j + 1}": float(x) for j, x in enumerate(g)},
                }
            )
    return rows


def run_campaign(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    k_star: int,
    settings: Mapping[str, Any],
    safety: Any,
    seed: int,
    quiet: bool = True,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Drive every cell of the grid (module docstring) without and with ``safety``.

    ``base``: the training runs' platoon; ``fh``: seed -> vehicle -> FH-DDPG policy;
    ``seed``: the test seed whose child draws the lossy channel's losses (the same for
    every controller). Returns ``(campaign.csv rows, scenarios.csv rows)``.
    """
    sc = scenarios(settings, base.u_min)
    cells = list(_campaign_cells(base, fh, k_star, settings))
    total = sum(len(runs) * len(FILTERS) for *_, runs, _ in cells)
    rows: list[dict[str, Any]] = []
    with bar(total, "emergency braking", "roll-out", quiet) as progress:
        for pname, cname, cfg, batch, runs, _ in cells:
            for ctrl, run_seed, ctrls in runs:
                for filt in FILTERS:
                    traj = _rollout(batch, ctrls, cfg, seed, safety if filt == "on" else None)
                    rows += _run_rows(traj, batch, sc, pname, cname, ctrl, run_seed, filt)
                    progress.update(1)
    p0 = base.replace(standstill_mode="hold")
    scen_rows = []
    for s in sc:
        drive = derive_leader_inputs(s.profile(), p0)
        scen_rows.append(
            {
                "scenario": s.name,
                "speed": s.speed,
                "level": s.level,
                "restart": int(s.restart),
                "steps": drive.horizon,
                **drive.tracking(),
            }
        )
    return rows, scen_rows


def _run_rows(
    traj: Trajectory,
    batch: EpisodeBatch,
    sc: Sequence[BrakeScenario],
    platoon: str,
    channel: str,
    controller: str,
    seed: int | str,
    filt: str,
) -> list[dict[str, Any]]:
    """One ``campaign.csv`` row (:data:`CAMPAIGN_COLUMNS`) per episode of ``traj``."""
    m = braking_metrics(traj, batch.params, batch.lengths)
    gone = diverged(m)
    out = []
    for b in range(batch.inputs.shape[0]):
        hit = np.flatnonzero(m["collision"][b] > 0) + 1
        out.append(
            {
                "platoon": platoon,
                "scenario": sc[int(batch.drive[b])].name,
                "channel": channel,
                "controller": controller,
                "seed": seed,
                "filter": filt,
                "episode": int(batch.episode[b]),
                "row": b,
                "steps": int(batch.lengths[b]),
                "collided": int(hit.size > 0),
                "collided_followers": int(hit.size),
                "collided_vehicles": " ".join(str(j) for j in hit),
                "diverged": int(gone[b]),
                "min_gap": float(m["min_gap"][b].min()),
                "min_time_gap": float(m["min_time_gap"][b].min()),
                "strongest_decel": float(m["strongest_decel"][b].min()),
                "jerk_max": float(m["jerk_max"][b].max()),
                "min_speed": float(m["min_speed"][b].min()),
                "spacing_max": float(m["spacing_max"][b].max()),
                "return_per_10s": float(m["return"][b].sum() * 100.0 / batch.lengths[b]),
                "interventions": int(m["interventions"][b].sum()),
                "intervention_max": float(m["intervention_max"][b].max()),
                "intervention_sum": float(m["intervention_sum"][b].sum()),
            }
        )
    return out


def gaussian_cost(
    spec: TrainSpec, fh: Mapping[int, Mapping[int, Any]], safety: Any
) -> list[dict[str, Any]]:
    """The cost of safety on the training runs' own test set (Gaussian leader, the preset's
    ``K``, the paper's start and model): per controller (FH-DDPG per seed, with its
    time-indexed actors; finite-horizon LQR; MPC; CACC) the platoon return per 10 s without
    and with the filter and their paired difference per episode with a 95 % interval."""
    from v2xplatoon.control.lqr import default_controllers
    from v2xplatoon.sim.evaluation import test_leader_inputs

    p = spec.platoon_params()
    inputs = test_leader_inputs(
        make_leader(p, spec.leader_std), spec.eval_episodes, p.horizon, spec.eval_seed
    )
    runs: list[tuple[str, int | str, Mapping[int, Controller]]] = [
        ("FH-DDPG", s, pols) for s, pols in fh.items()
    ]
    runs += [
        ("LQR", "-", default_controllers(p)),
        ("MPC", "-", platoon_controllers("mpc", p, context={"mpc_horizon": 20})),
        ("CACC", "-", platoon_controllers("cacc", p)),
    ]
    scale = 100.0 / p.horizon
    rows = []
    for name, seed, ctrls in runs:
        off = rollout(p, ctrls, inputs)
        on = rollout(p, ctrls, inputs, safety=safety)
        r_off = off.rewards[:, :, 1:].sum(axis=(0, 2)) * scale
        r_on = on.rewards[:, :, 1:].sum(axis=(0, 2)) * scale
        diff = paired_difference(r_on, r_off)
        m_on = braking_metrics(on, p)
        rows.append(
            {
                "controller": name,
                "seed": seed,
                "episodes": int(r_off.size),
                "return_off": float(r_off.mean()),
                "return_on": float(r_on.mean()),
                "difference": diff.mean,
                "difference_low": diff.low,
                "difference_high": diff.high,
                "cost_percent": _cost_percent(diff.mean, float(r_off.mean())),
                "collided_off": int(off.collided.any(axis=1).sum()),
                "collided_on": int(on.collided.any(axis=1).sum()),
                "intervened_episodes": int((m_on["interventions"].sum(axis=1) > 0).sum()),
            }
        )
    return rows


def _cost_percent(difference: float, reference: float) -> float:
    """How much of the return the filter costs [%] (> 0: the return got worse)."""
    if not reference:
        return float("nan")
    return float(-100.0 * difference / abs(reference)) + 0.0  # + 0.0: no "-0.000 %"


def cycles_cost(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    k_star: int,
    safety: Any,
    seconds: float | None,
    profiles: Sequence[str] = PROFILE_NAMES,
    quiet: bool = True,
) -> list[dict[str, Any]]:
    """The cost of safety on the drive cycles and manoeuvres (cut to ``seconds``), on the
    training runs' platoon under ``standstill_mode = "hold"``: per profile and controller
    (as ``reproduce drive-cycles`` deploys them) the platoon return per 10 s without and
    with the filter, collisions and interventions."""
    p = base.replace(standstill_mode="hold")
    drives = [derive_leader_inputs(truncate_profile(get_profile(n), seconds), p) for n in profiles]
    batch = stack_drives(p, drives, 1)
    runs = _controller_runs(batch.params, fh, k_star)
    rows = []
    with bar(len(runs) * len(FILTERS), "safety cost, drive cycles", "roll-out", quiet) as progress:
        for name, seed, ctrls in runs:
            got = {}
            for filt in FILTERS:
                traj = _rollout(batch, ctrls, None, 0, safety if filt == "on" else None)
                got[filt] = braking_metrics(traj, batch.params, batch.lengths)
                progress.update(1)
            for i, d in enumerate(drives):
                per10 = {f: float(got[f]["return"][i].sum() * 100.0 / d.horizon) for f in FILTERS}
                gone = {
                    f: bool(diverged({"return": got[f]["return"][i : i + 1]})[0]) for f in FILTERS
                }
                rows.append(
                    {
                        "profile": d.name,
                        "controller": name,
                        "seed": seed,
                        "return_off": per10["off"],
                        "return_on": per10["on"],
                        "cost_percent": _cost_percent(per10["on"] - per10["off"], per10["off"]),
                        "collided_off": int(got["off"]["collision"][i].sum()),
                        "collided_on": int(got["on"]["collision"][i].sum()),
                        "min_gap_off": float(got["off"]["min_gap"][i].min()),
                        "min_gap_on": float(got["on"]["min_gap"][i].min()),
                        "diverged_off": int(gone["off"]),
                        "interventions": int(got["on"]["interventions"][i].sum()),
                    }
                )
    return rows


def worst_series(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    k_star: int,
    settings: Mapping[str, Any],
    safety: Any,
    seed: int,
    worst: Mapping[str, str],
) -> list[dict[str, Any]]:
    """``series_worst.csv`` rows: speed and gap of every vehicle over time in the run
    ``worst`` (a ``campaign.csv`` row), replayed without and with the filter."""
    for pname, cname, cfg, batch, runs, _ in _campaign_cells(base, fh, k_star, settings):
        if (pname, cname) != (worst["platoon"], worst["channel"]):
            continue
        ctrls = next(c for n, s, c in runs if (n, str(s)) == (worst["controller"], worst["seed"]))
        b, p = int(worst["row"]), batch.params
        rows = []
        for filt in FILTERS:
            traj = _rollout(batch, ctrls, cfg, seed, safety if filt == "on" else None)
            gap = gap_series(traj, p)[:, b]
            for k in range(int(batch.lengths[b]) + 1):
                for j in range(p.n_vehicles):
                    rows.append(
                        {
                            "filter": filt,
                            "vehicle": j,
                            "t": round(k * p.dt, 6),
                            "speed": f"{traj.velocity[k, b, j]:.4f}",
                            "gap": "" if j == 0 else f"{gap[k, j - 1]:.4f}",
                        }
                    )
        return rows
    raise ValueError(f"worst run: no cell {worst['platoon']!r}, {worst['channel']!r}")


def reproduce_emergency_braking(
    out_dir: str | Path,
    preset_name: str = "quick",
    platoon_dir: str | Path | None = None,
    safety: str = DEFAULT_SAFETY,
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the campaign (module docstring); returns the summary rows and timings.

    ``platoon_dir``: an existing ``reproduce platoon`` results folder; without it the five
    P4 stages are trained in ``out_dir/platoon`` with the platoon preset ``preset_name``
    (resumable). ``safety``: the filter, in ``--safety`` syntax.
    """
    from v2xplatoon.control.safety import parse_safety

    if preset_name not in EB_PRESETS:
        raise ValueError(f"preset: unknown {preset_name!r}; available: {sorted(EB_PRESETS)}")
    if parse_safety(safety) is None:  # before any training
        raise ValueError(f"safety: the campaign compares with a filter; got {safety!r}")
    settings = EB_PRESETS[preset_name]
    drive = DRIVE_PRESETS[settings["drive"]]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    spec, fh, platoon_dir = platoon_policies(
        out, platoon_dir, preset_name, backend, workers, quiet, timings
    )
    base = spec.platoon_params()

    with one_torch_thread():
        t0 = time.perf_counter()
        horizon = next(iter(next(iter(fh.values())).values())).horizon
        k_star, mean_by_k, sel_rows = choose_k_star(
            base, fh, spec.leader_model(base), horizon, drive
        )
        columns = ["seed", "k", "platoon_return_per_10s", "min_gap"]
        write_csv(out / "k_selection.csv", sel_rows, columns)
        timings["select_k_s"] = time.perf_counter() - t0
        context = {
            "preset": preset_name,
            "platoon_dir": relative_to(platoon_dir, out),
            "k_mean": mean_by_k,
        }
        summary = campaign_files(out, spec, fh, k_star, settings, safety, context, timings, quiet)
    return {"summary": summary, "timings": timings, "k_star": k_star}


def campaign_files(
    out: Path,
    spec: TrainSpec,
    fh: Mapping[int, Mapping[int, Any]],
    k_star: int,
    settings: Mapping[str, Any],
    safety: str,
    context: Mapping[str, Any],
    timings: dict[str, float] | None = None,
    quiet: bool = True,
) -> list[dict[str, Any]]:
    """Run the campaign, the worst-run replay and the cost of safety for the FH-DDPG
    policies ``fh`` (seed -> vehicle -> policy, deployed as actor ``k_star``) of the
    training runs ``spec``, and write every file into ``out``; returns the summary rows.

    ``settings``: an :data:`EB_PRESETS` entry; ``safety``: the filter's ``--safety`` text;
    ``context``: recorded in ``emergency_braking.json`` (``preset``, ``platoon_dir``,
    ``k_mean``); ``timings`` [s]: extended with this part's stages and written.
    """
    from v2xplatoon.control.safety import parse_safety

    flt = parse_safety(safety)
    if flt is None:
        raise ValueError(f"safety: the campaign compares with a filter; got {safety!r}")
    timings = dict(timings or {})
    start = time.perf_counter()
    base = spec.platoon_params()
    t0 = time.perf_counter()
    rows, scen_rows = run_campaign(base, fh, k_star, settings, flt, spec.eval_seed, quiet)
    write_csv(out / "campaign.csv", rows, CAMPAIGN_COLUMNS)
    write_csv(out / "scenarios.csv", scen_rows, list(scen_rows[0]))
    bounds = reaction_bounds(base, settings)
    write_csv(out / "reaction_bound.csv", bounds, list(bounds[0]))
    timings["campaign_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    worst = worst_run(read_rows(out / "campaign.csv"))
    series = worst_series(base, fh, k_star, settings, flt, spec.eval_seed, worst)
    write_csv(out / "series_worst.csv", series, SERIES_COLUMNS)
    timings["worst_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    write_csv(out / "safety_cost_gaussian.csv", gaussian_cost(spec, fh, flt), COST_GAUSSIAN_COLUMNS)
    timings["cost_gaussian_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cycles = cycles_cost(base, fh, k_star, flt, settings["cycle_seconds"], quiet=quiet)
    write_csv(out / "safety_cost_cycles.csv", cycles, COST_CYCLE_COLUMNS)
    timings["cost_cycles_s"] = time.perf_counter() - t0
    timings["campaign_total_s"] = time.perf_counter() - start
    atomic_write_json(out / "timings.json", timings)

    record = {
        **context,
        "seeds": list(fh),
        "k_star": k_star,
        "safety": flt.spec(),
        "channels": CHANNELS,
        "channel_episodes": settings["channel_episodes"],
        "platoons": {name: list(make(base).driveline_tau) for name, make in PLATOONS.items()},
        "trained_tau": list(base.driveline_tau),
        "cycle_seconds": settings["cycle_seconds"],
        "worst": dict(worst),
        # the Gaussian episodes' start (the paper's): h < 0 is outside the certified set
        # (with latch: of the full-braking certificate it latches, docs/safety.md §2.4)
        "start_barrier": [
            float(h)
            for h in (flt.full_braking if flt.latched else flt).barrier(
                SimState(dynamics.initial_state(base, 1)), base
            )[0]
        ],
    }
    atomic_write_json(out / "emergency_braking.json", record)
    fig_worst(out / "series_worst.csv", out / "fig_worst.png", worst)
    return write_markdown(out)


def write_markdown(out: str | Path) -> list[dict[str, Any]]:
    """``emergency_braking.md``, ``campaign_summary.csv`` and ``campaign_totals.csv`` from
    the files of ``out``."""
    out = Path(out)
    rows = read_rows(out / "campaign.csv")
    keys = ("platoon", "scenario", "channel", "controller", "filter")
    summary = campaign_summary(rows, keys)
    totals = campaign_summary(rows, ("platoon", "controller", "filter"))
    write_csv(out / "campaign_summary.csv", summary, [*keys, *SUMMARY_COLUMNS])
    write_csv(
        out / "campaign_totals.csv", totals, ["platoon", "controller", "filter", *SUMMARY_COLUMNS]
    )
    text = emergency_braking_markdown(
        summary,
        totals,
        read_rows(out / "scenarios.csv"),
        read_rows(out / "safety_cost_gaussian.csv"),
        read_rows(out / "safety_cost_cycles.csv"),
        read_json(out / "emergency_braking.json"),
        read_json(out / "timings.json"),
        read_rows(out / "reaction_bound.csv") if (out / "reaction_bound.csv").exists() else [],
    )
    atomic_write_text(out / "emergency_braking.md", text)
    return summary
