"""``v2xplatoon reproduce channel``: the value of V2X information under a lossy, late channel.

Vehicle 4 of the paper's platoon is trained with FH-DDPG under P1 (no V2X), P4, PLF,
TPF and P5 - and, on channels that lose messages, the age variants of the four V2X
SSDPs - under every channel of a grid (docs/channel.md §8). On a fixed delay ``d`` without
loss the four V2X SSDPs are also trained with the vehicle's own last ``d`` inputs
(``P4+act3``; a second ensemble, ``runs/<channel>_act``), beside their exact optimal linear
feedback under the delay (``delay-optimal linear``), and ``history.csv`` pairs each with
its SSDP without the inputs. Every vehicle's V2X
fields go through the same channel; the other followers run clipped LQR(P4) on what
they receive. The FH-DDPG settings are the platoon preset's (``smoke`` -> ``smoke``,
``quick`` and ``full`` -> ``quick``), read from :mod:`.presets` at run time.

Beside the trained runs, on the same test set and channel: clipped LQR on P1 and P4,
LQR(P4) with the age-based predictor, CACC on P4, and - for a fixed delay without loss
- the exact expected return of LQR(P4) (docs/channel.md §7). Files: ``channel.csv``,
``channel.md`` (table, paired differences Pm - P1 with 95 % intervals, the reading in
words), ``references.csv`` (per-episode returns of the references),
``fig_channel_return.png`` and ``string_stability.{csv,md}`` (CACC's peak and smallest
string-stable headway against the delay). On channels with loss bursts, ``fallback.csv``
and a section of ``channel.md`` compare hold-last-value with the fallback to on-board
control (:data:`CHANNEL_FALLBACK`; docs/channel.md §10), evaluation only: FH-DDPG members
fall back to the P1 run of their seed, LQR (P4) and CACC (P4) to ACC (and LQR (P4) to
LQR (P1)).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.fallback import FallbackConfig
from v2xplatoon.experiments.channel_render import (
    CHANNEL_COLUMNS,
    FALLBACK_COLUMNS,
    HISTORY_COLUMNS,
    channel_markdown,
    fallback_markdown,
    history_markdown,
    string_stability_markdown,
)
from v2xplatoon.experiments.common import run_all
from v2xplatoon.experiments.presets import preset
from v2xplatoon.io import atomic_write_json, atomic_write_text, read_json, read_rows, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import RunFolder, run_dir
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import train_job
from v2xplatoon.sim.channel import ChannelConfig, observed_ssdp
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import get_ssdp, with_history, without_age
from v2xplatoon.stats import mean_interval, paired_difference

__all__ = [
    "CHANNEL_PRESETS",
    "CHANNEL_SSDPS",
    "HISTORY_SSDPS",
    "history_ssdps",
    "history_rows",
    "ChannelPoint",
    "channel_grid",
    "channel_jobs",
    "reproduce_channel",
    "reference_returns",
    "channel_rows",
    "write_channel_results",
    "string_stability_rows",
    "string_stability_table",
    "seed_differences",
    "CHANNEL_FALLBACK",
    "fallback_points",
    "fallback_rows",
]

CHANNEL_SSDPS = ("P1", "P4", "PLF", "TPF", "P5")
"""SSDPs vehicle 4 is trained under, P1 (no V2X) first."""
AGE_SSDPS = ("P4", "PLF", "TPF", "P5")
"""SSDPs also trained with the age feature on channels that lose messages (with a fixed
delay and no loss every age is the delay itself: the feature carries nothing)."""
HISTORY_SSDPS = ("P4", "PLF", "TPF", "P5")
"""SSDPs also trained with the vehicle's own last ``d`` inputs on a fixed delay ``d`` without
loss (:func:`history_ssdps`)."""


@dataclass(frozen=True)
class ChannelPoint:
    """One channel of the grid."""

    delivery: float
    """Delivery ratio ``1 - loss``."""
    delay: int = 0
    """Fixed delay [steps]."""
    burst: float = 1.0
    """Mean loss-burst length [packets] (1: Bernoulli)."""

    @property
    def config(self) -> ChannelConfig:
        """The channel's :class:`ChannelConfig`."""
        return ChannelConfig(
            delay=self.delay, loss=round(1.0 - self.delivery, 12), burst=self.burst
        )

    @property
    def slug(self) -> str:
        """Run-folder name, e.g. ``q0.7_d0_b5``."""
        return f"q{self.delivery:g}_d{self.delay}_b{self.burst:g}"


_Q = (1.0, 0.9, 0.7, 0.5)
CHANNEL_PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "platoon": "smoke",
        "seeds": [0, 1],
        "channels": [ChannelPoint(1.0), ChannelPoint(0.7), ChannelPoint(1.0, 1)],
        "ss_delays": [0, 1, 2, 3, 4, 5],
    },
    "quick": {
        "platoon": "quick",
        "seeds": [0, 1, 2, 3, 4],
        "channels": [ChannelPoint(q) for q in _Q]
        + [ChannelPoint(1.0, 1), ChannelPoint(1.0, 3), ChannelPoint(0.7, 0, 5.0)],
        "ss_delays": [0, 1, 2, 3, 4, 5],
    },
    "full": {
        "platoon": "quick",
        "seeds": [0, 1, 2, 3, 4],
        "channels": [
            ChannelPoint(q, d, b)
            for q in _Q
            for d in (0, 1, 3)
            for b in (1.0, 5.0)
            if not (q == 1.0 and b != 1.0)
        ],
        "ss_delays": [0, 1, 2, 3, 4, 5],
    },
}
"""Channel grids; ``platoon`` names the platoon preset whose FH-DDPG settings are used
(``--set`` overrides replace them)."""


CHANNEL_FALLBACK = FallbackConfig(age=10, back=1)
"""The fallback compared with hold-last-value on burst channels: on board while a needed
message is older than 10 steps, back at the first fresh step; chosen on the validation
seed (docs/channel.md §10)."""


def channel_grid(name: str) -> dict[str, Any]:
    """The preset ``name`` (``ValueError`` lists the names)."""
    if name not in CHANNEL_PRESETS:
        raise ValueError(f"preset: unknown preset {name!r}; available: {sorted(CHANNEL_PRESETS)}")
    return CHANNEL_PRESETS[name]


def _ssdps(point: ChannelPoint) -> list[str]:
    """The grid point's SSDPs: age variants too where messages are lost (a fixed delay's
    ages are constant)."""
    ssdps = list(CHANNEL_SSDPS)
    if point.delivery < 1.0:
        aged = ChannelConfig(age=True)  # trained as explicit age variants, under age = false
        ssdps += [observed_ssdp(s, aged).name for s in AGE_SSDPS]
    return ssdps


def history_ssdps(point: ChannelPoint) -> list[str]:
    """The delay-aware SSDPs of a grid point: on a fixed delay ``d >= 1`` without loss, each
    of :data:`HISTORY_SSDPS` with the vehicle's own last ``d`` inputs (``P4+act3``,
    :func:`~v2xplatoon.sim.ssdp.with_history`); none elsewhere."""
    if point.delivery < 1.0 or point.delay < 1:
        return []
    return [with_history(s, point.delay).name for s in HISTORY_SSDPS]


def _history_slug(point: ChannelPoint) -> str:
    """Run-folder name of a point's delay-aware ensemble, e.g. ``q1_d3_b1_act``."""
    return f"{point.slug}_act"


def channel_jobs(
    out: Path, preset_name: str, overrides: Mapping[str, Any] | None = None
) -> list[Job]:
    """One training job (an ensemble) per channel of the grid, then one per channel with
    delay-aware SSDPs (:func:`history_ssdps`)."""
    grid = channel_grid(preset_name)
    base = preset("platoon", grid["platoon"], overrides)["spec"]

    def job(slug: str, ssdps: list[str], point: ChannelPoint) -> Job:
        spec = TrainSpec.from_dict(
            {
                **base,
                "scenario": "platoon",
                "vehicle": 4,
                "seeds": list(grid["seeds"]),
                "ssdps": ssdps,
                "channel": point.config.to_dict(),
            }
        )
        return train_job(f"channel_{slug}", spec, run_dir(out, slug))

    points = grid["channels"]
    jobs = [job(p.slug, _ssdps(p), p) for p in points]
    return jobs + [job(_history_slug(p), history_ssdps(p), p) for p in points if history_ssdps(p)]


def reproduce_channel(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> Path:
    """Train every channel's ensemble (resuming finished ones), evaluate the references and
    write the files of the module docstring."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = channel_grid(preset_name)
    jobs = channel_jobs(out, preset_name, overrides)
    all_specs = {j.name: TrainSpec.from_dict(j.spec) for j in jobs}
    members = {name: len(spec.members) for name, spec in all_specs.items()}
    # the larger ensembles first: the pool's last job is then a short one
    run_all(
        sorted(jobs, key=lambda j: -members[j.name]), "channel FH-DDPG", backend, workers, quiet
    )
    points = list(grid["channels"])
    specs = [all_specs[f"channel_{point.slug}"] for point in points]
    refs = [reference_returns(spec) for spec in specs]
    for j in jobs:
        folder = Path(j.out_dir)
        atomic_write_json(folder / "safety.json", trained_safety(all_specs[j.name], folder))
    rows = []
    for point, (returns, summary) in zip(points, refs, strict=True):
        for name, ret in returns.items():
            rows += [
                {"channel": point.slug, "controller": name, "episode": e, "return": repr(float(r))}
                for e, r in enumerate(ret)
            ]
        summary_path = out / "references" / f"{point.slug}.json"
        summary_path.parent.mkdir(exist_ok=True)
        atomic_write_json(summary_path, summary)
    write_csv(out / "references.csv", rows, ["channel", "controller", "episode", "return"])
    string_stability_table(out, specs[0].platoon_params(), grid["ss_delays"])
    bursts = fallback_points(points)
    if bursts:
        fb_rows = [
            row
            for point, spec in zip(points, specs, strict=True)
            if point in bursts
            for row in fallback_rows(spec, run_dir(out, point.slug), point)
        ]
        write_csv(out / "fallback.csv", fb_rows, FALLBACK_COLUMNS)
    return write_channel_results(out, points, preset_name)


def fallback_points(points: Sequence[ChannelPoint]) -> list[ChannelPoint]:
    """The grid's channels with loss bursts (``burst > 1``), where the fallback is compared."""
    return [p for p in points if p.burst > 1.0 and p.delivery < 1.0]


def fallback_rows(
    spec: TrainSpec,
    folder: Path,
    point: ChannelPoint,
    config: FallbackConfig = CHANNEL_FALLBACK,
) -> list[dict[str, Any]]:
    """``fallback.csv`` rows of one channel: hold-last-value against the fallback on the
    spec's test set and channel, paired per episode.

    References (other followers on clipped LQR(P4)): LQR (P4) to ACC and to LQR (P1),
    CACC (P4) to ACC. FH-DDPG: every member reading V2X fields to the P1 member of its
    seed (members without one are left out), seed-averaged per SSDP.
    """
    from v2xplatoon.control.cacc import cacc_controller
    from v2xplatoon.control.fallback import acc_controller, reads_v2x, with_fallback
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.runs.spec import load_policies
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    p = spec.platoon_params()
    episodes, seed = spec.eval_episodes, spec.eval_seed
    task = make_task("platoon", ssdp="P4", vehicle=4, params=p, channel=spec.channel)
    acc = acc_controller(p, 4)
    refs: dict[str, tuple[Controller, dict[str, Controller]]] = {
        "LQR (P4)": (
            lqr_controller(p, 4, "P4"),
            {"ACC": acc, "LQR (P1)": lqr_controller(p, 4, "P1")},
        ),
        "CACC (P4)": (cacc_controller(p, 4, "P4"), {"ACC": acc}),
    }
    rows = []
    for name, (ctrl, laws) in refs.items():
        hold = evaluate_task(task, ctrl, episodes, seed)
        for law, onboard in laws.items():
            wrapped = with_fallback(ctrl, onboard, config, task)
            res = evaluate_task(task, wrapped, episodes, seed)
            rows.append(
                _fallback_row(point, name, "P4", "off", law, [hold], [res], [wrapped.stats()])
            )
    policies = load_policies(folder)
    found: dict[str, tuple[list[Any], list[Any], list[dict[str, float]]]] = {}
    for (ssdp, s), pol in policies.items():
        p1 = policies.get(("P1", s))
        member = spec.task(ssdp, s)
        if p1 is None or not reads_v2x(member.ssdp, member.vehicle, p.n_vehicles):
            continue
        wrapped = with_fallback(pol, p1, config, member)
        res = evaluate_task(member, wrapped, episodes, seed)
        holds, fbs, stats = found.setdefault(ssdp, ([], [], []))
        holds.append(evaluate_task(member, pol, episodes, seed))
        fbs.append(res)
        stats.append(wrapped.stats())
    order = sorted(found, key=lambda x: (CHANNEL_SSDPS.index(_label(x)[0]), x))
    for ssdp in order:
        base, age = _label(ssdp)
        rows.append(
            _fallback_row(point, f"FH-DDPG ({base})", base, age, "FH-DDPG (P1)", *found[ssdp])
        )
    return rows


def _fallback_row(
    point: ChannelPoint,
    controller: str,
    ssdp: str,
    age: str,
    onboard: str,
    holds: Sequence[Any],
    fallbacks: Sequence[Any],
    stats: Sequence[Mapping[str, float]],
) -> dict[str, Any]:
    """One ``fallback.csv`` row from the paired evaluations of ``len(holds)`` runs."""
    hold = np.mean([r.returns for r in holds], axis=0)  # seed-averaged per episode
    fb = np.mean([r.returns for r in fallbacks], axis=0)
    ci, diff = mean_interval(fb), paired_difference(fb, hold)
    hold_safety = [safety(r.trajectory) for r in holds]
    fb_safety = [safety(r.trajectory) for r in fallbacks]
    return {
        **_point_cells(point),
        "controller": controller,
        "ssdp": ssdp,
        "age": age,
        "onboard": onboard,
        "runs": len(holds),
        "hold_mean": float(hold.mean()),
        "mean": ci.mean,
        "ci_low": ci.low,
        "ci_high": ci.high,
        "diff_hold": diff.mean,
        "diff_low": diff.low,
        "diff_high": diff.high,
        "onboard_fraction": float(np.mean([st["onboard_fraction"] for st in stats])),
        "switches": float(np.mean([st["switches"] for st in stats])),
        "min_gap_vehicle_hold": min(x["min_gap_vehicle"] for x in hold_safety),
        "collisions_vehicle_hold": sum(x["collisions_vehicle"] for x in hold_safety),
        "min_gap_vehicle": min(x["min_gap_vehicle"] for x in fb_safety),
        "collisions_vehicle": sum(x["collisions_vehicle"] for x in fb_safety),
        "collisions": sum(x["collisions"] for x in fb_safety),
    }


def safety(trajectory: Any, vehicle: int = 4) -> dict[str, Any]:
    """Smallest gap [m] and collided episodes, of ``vehicle`` and of every follower."""
    gap = trajectory.min_gap  # (B, N - 1), follower j in column j - 1
    return {
        "min_gap_vehicle": float(gap[:, vehicle - 1].min()),
        "collisions_vehicle": int((gap[:, vehicle - 1] <= 0).sum()),
        "min_gap": float(gap.min()),
        "collisions": int((gap <= 0).any(axis=1).sum()),
    }


def trained_safety(spec: TrainSpec, folder: Path) -> dict[str, Any]:
    """``member name -> safety`` of every trained member of ``folder`` on the spec's test set
    and channel."""
    from v2xplatoon.runs.folder import member_name
    from v2xplatoon.runs.spec import load_policies
    from v2xplatoon.sim.evaluation import evaluate_task

    out = {}
    for (ssdp, seed), pol in load_policies(folder).items():
        res = evaluate_task(spec.task(ssdp, seed), pol, spec.eval_episodes, spec.eval_seed)
        out[member_name(ssdp, seed)] = {"ssdp": ssdp, "seed": seed, **safety(res.trajectory)}
    return out


def reference_returns(spec: TrainSpec) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Per-episode returns ``(episodes,)`` and summaries of the references under the spec's
    channel, on its test set; other followers on clipped LQR(P4)."""
    from v2xplatoon.control.cacc import cacc_controller
    from v2xplatoon.control.channel_refs import delayed_expected_returns, predictor
    from v2xplatoon.control.lqr import LinearController, default_controllers, lqr_controller
    from v2xplatoon.control.optimal_linear import optimal_linear_controller, optimal_linear_gains
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    p = spec.platoon_params()
    cfg = spec.channel
    lqr4 = lqr_controller(p, 4, "P4")
    cands: dict[str, tuple[str, Controller]] = {
        "LQR (P1)": ("P1", lqr_controller(p, 4, "P1")),
        "LQR (P4)": ("P4", lqr4),
        "LQR (P4) + predictor": ("P4", predictor(lqr4, p, 4)),
        "CACC (P4)": ("P4", cacc_controller(p, 4, "P4")),
        # the exact optimum over linear feedback on P1 / P4 for the perfect channel, deployed
        # unchanged under every channel (docs/channel.md section 7)
        "optimal-linear (P1)": ("P1", optimal_linear_controller(p, 4, "P1")),
        "optimal-linear (P4)": ("P4", optimal_linear_controller(p, 4, "P4")),
    }
    # a fixed delay without loss: exact references (docs/channel.md section 7)
    fixed = None if cfg is None or cfg.loss != 0.0 else cfg.fixed_delay
    designed: dict[str, float] = {}
    if fixed:  # the exact optimum over linear feedback under the delay
        d = fixed
        for s in delay_reference_ssdps(d):
            name = f"delay-optimal linear ({s})"
            res = optimal_linear_gains(p, 4, s, leader_std=spec.leader_std, delay=d)
            cands[name] = (s, LinearController(get_ssdp(s), 4, res.gains, p.u_min, p.u_max))
            designed[name] = res.expected_return
    returns: dict[str, np.ndarray] = {}
    summary: dict[str, Any] = {}
    for name, (ssdp, ctrl) in cands.items():
        task = make_task("platoon", ssdp=ssdp, vehicle=4, params=p, channel=cfg)
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        returns[name] = res.returns
        summary[name] = {
            "mean": float(res.returns.mean()),
            "episodes": int(res.returns.size),
            **safety(res.trajectory),
        }
        if name in designed:
            summary[name]["exact"] = designed[name]
    if fixed is not None:
        exact = delayed_expected_returns(p, default_controllers(p), fixed, spec.leader_std)
        summary["LQR (P4)"]["exact"] = float(exact[4])
    return returns, summary


def delay_reference_ssdps(delay: int) -> list[str]:
    """The SSDPs whose exact optimal linear feedback under a fixed ``delay`` is a reference:
    P1, each of :data:`HISTORY_SSDPS` without and with the own last ``delay`` inputs, and
    P4 with ages (a deterministic offset under a fixed delay)."""
    pairs = [s for b in HISTORY_SSDPS for s in (b, with_history(b, delay).name)]
    return ["P1", *pairs, "P4+age"]


def _p1_of(reference: str) -> str:
    """The P1 reference a reference's ``Pm - P1`` is paired with: the P1 one of its family
    (optimal-linear, delay-optimal linear), else ``LQR (P1)``."""
    for family in ("optimal-linear", "delay-optimal linear"):
        if reference.startswith(family):
            return f"{family} (P1)"
    return "LQR (P1)"


def _label(ssdp: str) -> tuple[str, str]:
    """``(SSDP without ages, "on" / "off")`` of a member's SSDP name: its table cells."""
    return without_age(ssdp).name, "on" if get_ssdp(ssdp).age_max else "off"


def _rank(ssdp: str) -> tuple[int, str]:
    """Sort key of a member's SSDP: its base in :data:`CHANNEL_SSDPS` order, then the name."""
    return CHANNEL_SSDPS.index(_label(ssdp)[0].partition("+act")[0]), ssdp


def _trained(out: Path, point: ChannelPoint) -> tuple[dict[tuple[str, int], Any], dict[str, Any]]:
    """``(returns (ssdp, seed) -> (episodes,), safety by member)`` of a point's ensembles, the
    delay-aware one included."""
    drl: dict[tuple[str, int], Any] = {}
    evals: dict[str, Any] = {}
    for slug in (point.slug, _history_slug(point)):
        folder = RunFolder(run_dir(out, slug))
        if slug == point.slug or (folder.root / "safety.json").exists():
            drl.update(folder.read_eval_returns())
            evals.update(read_json(folder.root / "safety.json"))
    return drl, evals


def channel_rows(
    out: Path, points: Sequence[ChannelPoint]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``(channel.csv rows, channel_seeds.csv rows)`` from the run folders and the references'
    files of ``out`` only: per channel, every trained SSDP's seed-averaged mean and paired
    difference to P1, then every reference's."""
    ref_rows = read_rows(out / "references.csv")
    rows: list[dict[str, Any]] = []
    seed_rows: list[dict[str, Any]] = []
    for point in points:
        drl, evals = _trained(out, point)  # (ssdp, seed) -> returns; safety by member
        by_ssdp: dict[str, list[np.ndarray]] = {}
        for (ssdp, _seed), ret in sorted(drl.items()):
            by_ssdp.setdefault(ssdp, []).append(ret)
        order = sorted(by_ssdp, key=_rank)
        per_ep = {s: np.mean(by_ssdp[s], axis=0) for s in order}  # seed-averaged
        seed_rows += [
            {"channel": point.slug, "ssdp": _label(ssdp)[0], "age": _label(ssdp)[1], **d}
            for ssdp, diffs in seed_differences(drl).items()
            for d in diffs
        ]
        p1 = per_ep.get("P1")
        for ssdp, ret in per_ep.items():
            base, age = _label(ssdp)
            members = [v for v in evals.values() if v["ssdp"] == ssdp]
            ci = mean_interval(ret)
            diff = paired_difference(ret, p1) if p1 is not None and ssdp != "P1" else None
            rows.append(
                _row(point, f"FH-DDPG ({base})", base, age, ci, diff, members, len(members))
            )
        refs: dict[str, list[float]] = {}
        for r in ref_rows:
            if r["channel"] == point.slug:
                refs.setdefault(r["controller"], []).append(float(r["return"]))
        summ = read_json(out / "references" / f"{point.slug}.json")
        for name, vals in refs.items():
            ret = np.array(vals)
            base, age = _label(name[name.index("(") + 1 : name.index(")")])
            p1_name = _p1_of(name)
            diff = paired_difference(ret, np.array(refs[p1_name])) if name != p1_name else None
            row = _row(point, name, base, age, mean_interval(ret), diff, [summ[name]], 1)
            row["exact"] = summ[name].get("exact", "")
            rows.append(row)
    return rows, seed_rows


def history_rows(out: Path, points: Sequence[ChannelPoint]) -> list[dict[str, Any]]:
    """``history.csv`` rows: on each delay-aware point, every SSDP of :data:`HISTORY_SSDPS`
    with its own last ``d`` inputs minus without them. Learned: the seed-averaged returns
    paired on the test episodes, and each seed's run paired with the same seed's run
    (interval across seeds); optimum: the delay-optimal linear feedbacks' exact expected
    returns (unclipped) and their clipped returns paired on the test episodes."""
    refs: dict[tuple[str, str], list[float]] = {}
    for r in read_rows(out / "references.csv"):
        refs.setdefault((r["channel"], r["controller"]), []).append(float(r["return"]))
    rows = []
    for point in points:
        drl, _ = _trained(out, point)
        summ = read_json(out / "references" / f"{point.slug}.json")
        for base, ssdp in zip(HISTORY_SSDPS, history_ssdps(point), strict=False):
            seeds = sorted(s for (name, s) in drl if name == ssdp and (base, s) in drl)
            if not seeds:
                continue
            mine = np.mean([drl[ssdp, s] for s in seeds], axis=0)
            theirs = np.mean([drl[base, s] for s in seeds], axis=0)
            learned = paired_difference(mine, theirs)
            per_seed = [float(np.mean(drl[ssdp, s] - drl[base, s])) for s in seeds]
            across = mean_interval(per_seed) if len(seeds) > 1 else None
            opt, opt_base = f"delay-optimal linear ({ssdp})", f"delay-optimal linear ({base})"
            deployed = paired_difference(
                np.array(refs[point.slug, opt]), np.array(refs[point.slug, opt_base])
            )
            rows.append(
                {
                    **_point_cells(point),
                    "ssdp": base,
                    "history": point.delay,
                    "runs": len(seeds),
                    "learned": learned.mean,
                    "learned_low": learned.low,
                    "learned_high": learned.high,
                    "seeds_low": "" if across is None else across.low,
                    "seeds_high": "" if across is None else across.high,
                    "per_seed": " ".join(f"{v:+.6f}" for v in per_seed),
                    "exact": float(summ[opt]["exact"]) - float(summ[opt_base]["exact"]),
                    "deployed": deployed.mean,
                    "deployed_low": deployed.low,
                    "deployed_high": deployed.high,
                }
            )
    return rows


def write_channel_results(out: Path, points: Sequence[ChannelPoint], preset_name: str) -> Path:
    """``channel.csv``, ``channel_seeds.csv``, ``channel.md`` and the figure, from the run
    folders and the references' files only (:func:`channel_rows`)."""
    rows, seed_rows = channel_rows(out, points)
    write_csv(out / "channel.csv", rows, CHANNEL_COLUMNS)
    write_csv(out / "channel_seeds.csv", seed_rows, ["channel", "ssdp", "age", "seed", "diff_p1"])
    from v2xplatoon.experiments.plots import fig_channel_return

    fig_channel_return(out / "channel.csv", out / "fig_channel_return.png")
    text = channel_markdown(rows, preset_name, CHANNEL_SSDPS, seed_rows)
    history = history_rows(out, points)
    if history:
        write_csv(out / "history.csv", history, HISTORY_COLUMNS)
        text += "\n" + history_markdown(history)
    if fallback_points(points) and (out / "fallback.csv").exists():
        text += "\n" + fallback_markdown(read_rows(out / "fallback.csv"), CHANNEL_FALLBACK)
    atomic_write_text(out / "channel.md", text)
    return out / "channel.md"


def seed_differences(
    returns: Mapping[tuple[str, int], np.ndarray],
) -> dict[str, list[dict[str, Any]]]:
    """SSDP -> ``[{"seed", "diff_p1"}]``: each FH-DDPG run's mean return minus that of P1's run
    of the same seed, on the same test episodes (``returns``: ``(ssdp, seed) -> (episodes,)``;
    seeds without a P1 run are left out). The spread of these across seeds is the training
    variation the table's intervals, over test episodes, do not cover."""
    p1 = {seed: float(np.mean(r)) for (ssdp, seed), r in returns.items() if ssdp == "P1"}
    out: dict[str, list[dict[str, Any]]] = {}
    for (ssdp, seed), ret in sorted(returns.items()):
        if ssdp != "P1" and seed in p1:
            out.setdefault(ssdp, []).append(
                {"seed": seed, "diff_p1": float(np.mean(ret)) - p1[seed]}
            )
    return out


def _row(
    point: ChannelPoint,
    controller: str,
    ssdp: str,
    age: str,
    ci: Any,
    diff: Any,
    members: list[Mapping[str, Any]],
    runs: int,
) -> dict[str, Any]:
    return {
        **_point_cells(point),
        "controller": controller,
        "ssdp": ssdp,
        "age": age,
        "runs": runs,
        "mean": ci.mean,
        "ci_low": ci.low,
        "ci_high": ci.high,
        "diff_p1": "" if diff is None else diff.mean,
        "diff_low": "" if diff is None else diff.low,
        "diff_high": "" if diff is None else diff.high,
        "min_gap_vehicle": min(float(m["min_gap_vehicle"]) for m in members),
        "collisions_vehicle": sum(int(m["collisions_vehicle"]) for m in members),
        "min_gap": min(float(m["min_gap"]) for m in members),
        "collisions": sum(int(m["collisions"]) for m in members),
        "exact": "",
    }


def _point_cells(point: ChannelPoint) -> dict[str, Any]:
    """The cells naming a channel in ``channel.csv`` and ``fallback.csv``."""
    return {
        "channel": point.slug,
        "delivery": point.delivery,
        "delay": point.delay,
        "burst": point.burst,
    }


def string_stability_rows(
    params: Any, delays: Sequence[int], vehicles: Sequence[int] = (1, 2, 3, 4, 5)
) -> list[dict[str, Any]]:
    """PF CACC's peak ``sup |U_i / U_{i-1}|`` at the platoon's time headway and the smallest
    string-stable headway [s], one row per delay [steps] and follower."""
    from v2xplatoon.control.channel_refs import (
        delayed_string_stability_peak,
        min_string_stable_headway,
    )

    return [
        {
            "delay": d,
            "delay_s": d * params.dt,
            "vehicle": i,
            "time_gap": params.time_gap[i],
            "peak": delayed_string_stability_peak(params, i, d),
            "min_time_gap": min_string_stable_headway(params, i, d),
        }
        for d in delays
        for i in vehicles
    ]


def string_stability_table(
    out: Path, params: Any, delays: Sequence[int], vehicles: Sequence[int] = (1, 2, 3, 4, 5)
) -> Path:
    """``string_stability.{csv,md}`` of :func:`string_stability_rows`."""
    rows = string_stability_rows(params, delays, vehicles)
    write_csv(out / "string_stability.csv", rows, list(rows[0]))
    text = string_stability_markdown(rows, params.dt, delays, vehicles)
    return atomic_write_text(out / "string_stability.md", text)
