"""What ``reproduce emergency-braking`` writes, as text: the columns of its CSV files, the
summaries, the Markdown tables, the reading and the worst-case figure.

Everything here is a pure function of rows read back from the campaign's files;
:mod:`v2xplatoon.experiments.emergency_braking` computes them and writes the files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.safety import parse_safety
from v2xplatoon.experiments.drive_cycles_render import DIVERGED, csv_float
from v2xplatoon.io import read_rows

__all__ = [
    "CAMPAIGN_COLUMNS",
    "SUMMARY_COLUMNS",
    "COST_GAUSSIAN_COLUMNS",
    "COST_CYCLE_COLUMNS",
    "SERIES_COLUMNS",
    "campaign_summary",
    "worst_run",
    "reading",
    "emergency_braking_markdown",
    "fig_worst",
]

CAMPAIGN_COLUMNS = (
    "platoon",
    "scenario",
    "channel",
    "controller",
    "seed",
    "filter",
    "episode",
    "row",
    "steps",
    "collided",
    "collided_followers",
    "collided_vehicles",
    "diverged",
    "min_gap",
    "min_time_gap",
    "strongest_decel",
    "jerk_max",
    "min_speed",
    "spacing_max",
    "return_per_10s",
    "interventions",
    "intervention_max",
    "intervention_sum",
)
"""Columns of ``campaign.csv``: one run (one platoon episode) per row; the metrics are the
worst follower's (docs/emergency-braking.md §5)."""

SUMMARY_COLUMNS = (
    "runs",
    "collided_runs",
    "collided_followers",
    "diverged",
    "min_gap",
    "min_time_gap",
    "strongest_decel",
    "jerk_max",
    "min_speed",
    "interventions_per_run",
    "intervention_max",
)
"""Columns of ``campaign_summary.csv`` / ``campaign_totals.csv`` after the grouping keys."""

COST_GAUSSIAN_COLUMNS = (
    "controller",
    "seed",
    "episodes",
    "return_off",
    "return_on",
    "difference",
    "difference_low",
    "difference_high",
    "cost_percent",
    "collided_off",
    "collided_on",
    "intervened_episodes",
)
"""Columns of ``safety_cost_gaussian.csv`` (returns per 10 s, five followers summed)."""

COST_CYCLE_COLUMNS = (
    "profile",
    "controller",
    "seed",
    "return_off",
    "return_on",
    "cost_percent",
    "collided_off",
    "collided_on",
    "min_gap_off",
    "min_gap_on",
    "diverged_off",
    "interventions",
)
"""Columns of ``safety_cost_cycles.csv``."""

SERIES_COLUMNS = ("filter", "vehicle", "t", "speed", "gap")
"""Columns of ``series_worst.csv``."""

FOLLOWERS = 5


def campaign_summary(
    rows: Sequence[Mapping[str, str]], keys: Sequence[str]
) -> list[dict[str, Any]]:
    """One row per value of ``keys`` (in first-seen order) from ``campaign.csv`` rows.

    ``collided_runs``: runs with a collision / runs (collisions per platoon);
    ``collided_followers``: followers that collided / followers run; ``diverged``: runs
    that diverged (:func:`~v2xplatoon.sim.metrics.diverged`) / runs. The metric columns
    are worst cases over the runs that did not diverge (``nan`` when all did);
    ``interventions_per_run``: follower-steps at which the filter lowered an input, per run.
    """
    groups: dict[tuple[str, ...], list[Mapping[str, str]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for key, grp in groups.items():
        kept = [r for r in grp if r["diverged"] == "0"]

        def col(name: str, kept: list[Mapping[str, str]] = kept) -> np.ndarray:
            return np.array([csv_float(r[name]) for r in kept])

        def worst(name: str, fn: Any) -> float:
            vals = col(name)
            return float(fn(vals)) if vals.size else math.nan

        n = len(grp)
        out.append(
            {
                **dict(zip(keys, key, strict=True)),
                "runs": n,
                "collided_runs": f"{sum(int(r['collided']) for r in grp)}/{n}",
                "collided_followers": (
                    f"{sum(int(r['collided_followers']) for r in grp)}/{n * FOLLOWERS}"
                ),
                "diverged": f"{sum(int(r['diverged']) for r in grp)}/{n}",
                "min_gap": worst("min_gap", np.min),
                "min_time_gap": worst("min_time_gap", np.min),
                "strongest_decel": worst("strongest_decel", np.min),
                "jerk_max": worst("jerk_max", np.max),
                "min_speed": worst("min_speed", np.min),
                "interventions_per_run": float(np.mean([float(r["interventions"]) for r in grp])),
                "intervention_max": float(max(csv_float(r["intervention_max"]) for r in grp)),
            }
        )
    return out


def worst_run(rows: Sequence[Mapping[str, str]]) -> Mapping[str, str]:
    """The run without the filter with the smallest gap (the first of equals); diverged
    runs are skipped unless every run diverged."""
    off = [r for r in rows if r["filter"] == "off"] or list(rows)
    pool = [r for r in off if r["diverged"] == "0"] or off
    return min(pool, key=lambda r: csv_float(r["min_gap"]))


def _cell(value: Any, fmt: str) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float) and math.isnan(value):
        return DIVERGED
    if isinstance(value, float) and math.isinf(value):
        return "∞" if value > 0 else "−∞"
    return fmt.format(value)


_TABLE = (
    ("collided_runs", "platoons collided", "{}"),
    ("collided_followers", "followers collided", "{}"),
    ("diverged", "diverged", "{}"),
    ("min_gap", "min gap [m]", "{:.2f}"),
    ("min_time_gap", "min time gap [s]", "{:.2f}"),
    ("strongest_decel", "strongest decel. [m/s^2]", "{:.2f}"),
    ("jerk_max", "max jerk [m/s^3]", "{:.1f}"),
    ("min_speed", "min speed [m/s]", "{:.3f}"),
    ("interventions_per_run", "interventions per run", "{:.1f}"),
    ("intervention_max", "max intervention [m/s^2]", "{:.2f}"),
)


def summary_markdown(summary: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> str:
    """Summary rows as a Markdown table: the ``keys`` columns, then the metrics."""
    head = [*keys, *(h for _, h, _ in _TABLE)]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" if i < len(keys) else "---:" for i in range(len(head))) + "|",
    ]
    for r in summary:
        cells = [str(r[k]) for k in keys] + [_cell(r[k], f) for k, _, f in _TABLE]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _count(text: str) -> tuple[int, int]:
    done, _, of = text.partition("/")
    return int(done), int(of)


def _sum_counts(rows: Sequence[Mapping[str, Any]], key: str) -> tuple[int, int]:
    pairs = [_count(r[key]) for r in rows]
    return sum(a for a, _ in pairs), sum(b for _, b in pairs)


def reading(
    summary: Sequence[Mapping[str, Any]],
    totals: Sequence[Mapping[str, Any]],
    gauss: Sequence[Mapping[str, str]],
    cycles: Sequence[Mapping[str, str]],
    ctx: Mapping[str, Any],
    bounds: Sequence[Mapping[str, str]] = (),
) -> list[str]:
    """Sentences answering: does the filter prevent every collision, at what cost, and
    where do the controllers fail without it; which stops no controller survives from
    formation, and why a filter that guards against them costs return."""
    out = []
    on = [r for r in totals if r["filter"] == "on"]
    off = [r for r in totals if r["filter"] == "off"]
    hit, runs = _sum_counts(on, "collided_runs")
    bad_on = [r for r in summary if r["filter"] == "on" and not r["collided_runs"].startswith("0/")]
    if hit == 0:
        out.append(
            f"With the safety filter (`{ctx['safety']}`) no run collided: 0 of {runs} runs, "
            "every controller, platoon, scenario and channel."
        )
    else:
        where = "; ".join(
            f"{r['controller']} on {r['platoon']}, {r['scenario']}, {r['channel']} "
            f"({r['collided_runs']} runs)"
            for r in bad_on
        )
        out.append(
            f"With the safety filter (`{ctx['safety']}`) {hit} of {runs} runs still collided: "
            f"{where}."
        )
    parts = []
    for r in off:
        n, of = _count(r["collided_runs"])
        if n:
            cells = [
                s
                for s in summary
                if s["filter"] == "off"
                and (s["platoon"], s["controller"]) == (r["platoon"], r["controller"])
                and not s["collided_runs"].startswith("0/")
            ]
            parts.append(
                f"{r['controller']} on the {r['platoon']} platoon {n}/{of} runs "
                f"({r['collided_followers']} followers; in "
                + ", ".join(f"{c['scenario']} {c['channel']}" for c in cells)
                + ")"
            )
    out.append(
        "Without the filter: " + ("; ".join(parts) if parts else "no run collided either") + "."
    )
    gone = [r for r in totals if not r["diverged"].startswith("0/")]
    if gone:
        out.append(
            "Diverged runs (a spacing error beyond 100 m or a non-finite number, "
            "docs/driving.md §5): "
            + "; ".join(
                f"{r['controller']} ({r['filter']}) on {r['platoon']} {r['diverged']}" for r in gone
            )
            + "."
        )
    speeds = [r["min_speed"] for r in totals if math.isfinite(r["min_speed"])]
    if speeds:
        low = min(speeds)
        out.append(
            f'Lowest speed of any follower under `standstill_mode = "hold"`: {low:.3f} m/s'
            + (" (no vehicle rolled backwards)." if low >= 0.0 else " (below 0: rolled backwards).")
        )
    if "FH-DDPG" in {r["controller"] for r in totals} and "wide-lag" in ctx.get("platoons", {}):
        trained = ", ".join(f"{t:g}" for t in ctx["trained_tau"])
        wide = ", ".join(f"{t:g}" for t in ctx["platoons"]["wide-lag"])
        out.append(
            f"FH-DDPG on the wide-lag platoon (lags {wide} s) runs its policies outside their "
            f"training distribution: they were trained on the paper's lags ({trained} s), so "
            "those rows measure robustness to a changed platoon, not what FH-DDPG would learn "
            "on it; LQR, MPC and CACC are recomputed for the wide-lag model."
        )
    if gauss:
        by: dict[str, list[Mapping[str, str]]] = {}
        for r in gauss:
            by.setdefault(r["controller"], []).append(r)
        bits = []
        for name, rs in by.items():
            costs = [csv_float(r["cost_percent"]) for r in rs]
            lows = [csv_float(r["difference_low"]) for r in rs]
            highs = [csv_float(r["difference_high"]) for r in rs]
            bits.append(
                f"{name} {min(costs):.3f}–{max(costs):.3f} %"
                if len(rs) > 1
                else f"{name} {costs[0]:.3f} % (paired difference in "
                f"[{lows[0]:+.2e}, {highs[0]:+.2e}])"
            )
        worst = max(csv_float(r["cost_percent"]) for r in gauss)
        out.append(
            "Cost of safety on the Gaussian test episodes (return lost with the filter, % of "
            "the return without): " + "; ".join(bits) + f"; at most {worst:.3f} %."
        )
        start = ctx.get("start_barrier", [])
        below = [(j + 1, h) for j, h in enumerate(start) if h < 0]
        flt = parse_safety(ctx.get("safety"))
        if below and flt is not None and flt.latched:
            out.append(
                "Those episodes start outside the full-braking certificate: at the paper's "
                "start (each follower 1 m/s faster than its predecessor) its barrier is "
                + ", ".join(f"h = {h:.2f} m for follower {j}" for j, h in below)
                + f". The latched filter leaves every follower to the rule of brake = "
                f"{flt.brake:g} m/s² for its grace of {flt.grace:g} s, then holds each to the "
                "full-braking proof from the first step its barrier is >= 0 and steers the "
                "others towards it (docs/safety.md §2.4)."
            )
        elif below:
            out.append(
                "Those episodes start outside the filter's certified set: at the paper's "
                "start (each follower 1 m/s faster than its predecessor) the barrier is "
                + ", ".join(f"h = {h:.2f} m for follower {j}" for j, h in below)
                + ", so the filter brakes from the first step whatever the controller does "
                "(docs/emergency-braking.md §8)."
            )
    if cycles:
        fin = [r for r in cycles if math.isfinite(csv_float(r["cost_percent"]))]
        if fin:
            w = max(fin, key=lambda r: csv_float(r["cost_percent"]))
            crashes = sum(int(r["collided_off"]) > 0 for r in cycles)
            left = sum(int(r["collided_on"]) > 0 for r in cycles)
            out.append(
                "Cost of safety on the drive cycles (hold): largest "
                f"{csv_float(w['cost_percent']):.2f} % ({w['controller']}"
                + (f" seed {w['seed']}" if w["seed"] != "-" else "")
                + f", {w['profile']}); runs with a collision {crashes} of {len(cycles)} "
                f"without the filter, {left} with it."
            )
    out += _bound_reading(bounds)
    return out


def _bound_reading(bounds: Sequence[Mapping[str, str]]) -> list[str]:
    """The two bounds of the stop from formation in a sentence per platoon."""
    out = []
    for platoon in dict.fromkeys(r["platoon"] for r in bounds):
        rows = [r for r in bounds if r["platoon"] == platoon]
        hit = [r for r in rows if csv_float(r["min_gap"]) <= 0.0]
        lost = [r for r in rows if csv_float(r["min_room"]) <= 0.0]
        low = min(rows, key=lambda r: csv_float(r["min_gap"]))
        text = (
            f"Stops from formation, {platoon} platoon: with every follower braking at u_min "
            "from the leader's first braking step the smallest gap is "
            f"{csv_float(low['min_gap']):.2f} m (follower {low['worst_follower']}, "
            f"{low['scenario']})"
        )
        if not hit:
            text += (
                f", so every one of the {len(rows)} stops is survivable and a collision is "
                "the controller's (or the filter's) doing."
            )
        else:
            text += f"; that reaction collides in {len(hit)} of {len(rows)} scenarios"
            if lost:
                text += (
                    f", and in {len(lost)} no reaction can avoid a collision (the gaps ahead "
                    "of a follower sum to <= 0 even under full braking): only larger gaps "
                    "before the stop help."
                )
            else:
                least = min(csv_float(r["min_room"]) for r in rows)
                text += (
                    ", but none is lost from formation (the gaps ahead of every follower "
                    f"still sum to at least {least:.2f} m): surviving takes a coordinated "
                    "reaction, quick drivelines braking less than fully to leave room for "
                    "slower cars behind, or larger gaps before the stop."
                )
        out.append(text)
    return out


def _bound_table(bounds: Sequence[Mapping[str, str]]) -> list[str]:
    if not bounds:
        return []
    followers = sorted(k for k in bounds[0] if k.startswith("gap_"))
    head = ["platoon", "scenario", *(f"follower {k[4:]} [m]" for k in followers), "room [m]"]
    lines = [
        "## Stops from formation: what any controller can do",
        "",
        "Smallest gap of each follower when every follower brakes at u_min from the "
        "leader's first braking step on (the earliest and hardest reaction: the leader's "
        "input reaches every follower before it decides), starting in formation; room = "
        "the smallest sum of the gaps ahead of any follower under that reaction "
        "(`reaction_bound.csv`). Every gap > 0: the stop is survivable. Room <= 0: no "
        "reaction survives it. In between, only a coordinated one does.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * 2 + "---:|" * (len(followers) + 1),
    ]
    for r in bounds:
        cells = [r["platoon"], r["scenario"], *(f"{csv_float(r[k]):.2f}" for k in followers)]
        lines.append("| " + " | ".join([*cells, f"{csv_float(r['min_room']):.2f}"]) + " |")
    return [*lines, ""]


def _cost_tables(
    gauss: Sequence[Mapping[str, str]],
    cycles: Sequence[Mapping[str, str]],
    seconds: float | None,
) -> list[str]:
    lines = [
        "## Cost of safety: Gaussian test episodes",
        "",
        "The training runs' own test episodes (Gaussian leader, the preset's K, the paper's "
        "start state and model); return per 10 s of the five followers, without and with "
        "the filter, and their paired difference per episode (with - without, 95 % t-interval); "
        "cost = - difference / |return without| (> 0: the filter costs return).",
        "",
        "| controller | seed | episodes | return without | return with | difference | 95 % "
        "interval | cost [%] | collided episodes without / with | episodes with an "
        "intervention |",
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in gauss:
        lines.append(
            f"| {r['controller']} | {r['seed']} | {r['episodes']} | "
            f"{csv_float(r['return_off']):.4f} | {csv_float(r['return_on']):.4f} | "
            f"{csv_float(r['difference']):+.2e} | [{csv_float(r['difference_low']):+.2e}, "
            f"{csv_float(r['difference_high']):+.2e}] | {csv_float(r['cost_percent']):.3f} | "
            f"{r['collided_off']} / {r['collided_on']} | {r['intervened_episodes']} |"
        )
    lines += [
        "",
        "## Cost of safety: drive cycles",
        "",
        'One episode per profile (`standstill_mode = "hold"`, the platoon in formation at '
        "the profile's first speed)"
        + (f", each cut to its first {seconds:g} s" if seconds else "")
        + "; FH-DDPG per seed with actor k*.",
        "",
        "| profile | controller | seed | return without | return with | cost [%] | collided "
        "followers without / with | min gap without / with [m] | interventions |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in cycles:
        gone = r["diverged_off"] == "1"
        ret_off = DIVERGED if gone else f"{csv_float(r['return_off']):.4f}"
        gap_off = DIVERGED if gone else f"{csv_float(r['min_gap_off']):.2f}"
        cost = DIVERGED if gone else f"{csv_float(r['cost_percent']):.3f}"
        lines.append(
            f"| {r['profile']} | {r['controller']} | {r['seed']} | {ret_off} | "
            f"{csv_float(r['return_on']):.4f} | {cost} | {r['collided_off']} / "
            f"{r['collided_on']} | {gap_off} / {csv_float(r['min_gap_on']):.2f} | "
            f"{r['interventions']} |"
        )
    return lines


def emergency_braking_markdown(
    summary: Sequence[Mapping[str, Any]],
    totals: Sequence[Mapping[str, Any]],
    scen: Sequence[Mapping[str, str]],
    gauss: Sequence[Mapping[str, str]],
    cycles: Sequence[Mapping[str, str]],
    ctx: Mapping[str, Any],
    timings: Mapping[str, float],
    bounds: Sequence[Mapping[str, str]] = (),
) -> str:
    """The text of ``emergency_braking.md``.

    ``summary`` / ``totals``: :func:`campaign_summary` rows by (platoon, scenario,
    channel, controller, filter) and by (platoon, controller, filter); ``scen``,
    ``gauss``, ``cycles``: the rows of ``scenarios.csv``, ``safety_cost_gaussian.csv``,
    ``safety_cost_cycles.csv``; ``ctx``: ``emergency_braking.json``; ``timings`` [s];
    ``bounds``: the rows of ``reaction_bound.csv`` (none in folders written before it).
    """
    w = ctx["worst"]
    channels = ", ".join(f"{k} ({v or 'no channel'})" for k, v in ctx["channels"].items())
    lines = [
        "# Emergency braking: the whole platoon, with and without the safety filter",
        "",
        f"Preset `{ctx['preset']}`; FH-DDPG policies of vehicles 1-5 (P4) from "
        f"`{ctx['platoon_dir']}` (relative to this folder when inside it), seeds "
        f"{ctx['seeds']}, deployed as actor k* = {ctx['k_star']}; safety filter "
        f"`{ctx['safety']}`; channels {channels}, {ctx['channel_episodes']} runs per "
        'scenario under the lossy one; every vehicle with `standstill_mode = "hold"`. '
        "A run is one platoon episode (one scenario, channel run and FH-DDPG seed).",
        "",
        "## Reading",
        "",
        *[f"* {s}" for s in reading(summary, totals, gauss, cycles, ctx, bounds)],
        "",
        "## The whole campaign, per platoon and controller",
        "",
        summary_markdown(totals, ("platoon", "controller", "filter")),
        "",
        "filter: off = the controller alone, on = with the safety filter; platoons collided "
        "= runs in which some follower's gap reached 0 m / runs; followers collided = "
        "followers whose gap reached 0 m / followers run; diverged = runs with a spacing "
        "error beyond 100 m or a non-finite number (left out of the metric columns, which "
        "read `diverged` when every run diverged); the metrics are the worst follower and "
        "run: min time gap over speeds >= 1 m/s, strongest decel. = most negative "
        "acceleration, interventions = follower-steps at which the filter lowered the input, "
        "max intervention = the most it took off [m/s^2].",
        "",
        "## Per platoon and scenario",
        "",
        summary_markdown(summary, ("platoon", "scenario", "channel", "controller", "filter")),
        "",
        f"## The worst run: {w['controller']}"
        + (f" seed {w['seed']}" if w["seed"] != "-" else "")
        + f", {w['platoon']} platoon, {w['scenario']}, {w['channel']} channel",
        "",
        f"Smallest gap without the filter {csv_float(w['min_gap']):.2f} m"
        + (f" (vehicles {w['collided_vehicles']} collided)" if w["collided_vehicles"] else "")
        + "; `fig_worst.png` shows speed and gap over time without and with the filter "
        "(`series_worst.csv`).",
        "",
        *_cost_tables(gauss, cycles, ctx.get("cycle_seconds")),
        "",
        *_bound_table(bounds),
        "## Scenarios",
        "",
        "| scenario | speed [m/s] | level [m/s^2] | drives off again | steps | leader speed "
        "error max [m/s] | clipped steps [%] |",
        "|---|---:|---:|---|---:|---:|---:|",
    ]
    for r in scen:
        lines.append(
            f"| {r['scenario']} | {csv_float(r['speed']):g} | {csv_float(r['level']):g} | "
            f"{'yes' if r['restart'] == '1' else 'no'} | {r['steps']} | "
            f"{csv_float(r['speed_error_max']):.3f} | "
            f"{100 * csv_float(r['clipped_fraction']):.1f} |"
        )
    lines += [
        "",
        "Wall times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ".",
        "",
    ]
    return "\n".join(lines)


def fig_worst(csv_path: str | Path, out: str | Path, worst: Mapping[str, str]) -> Path:
    """Speed (top) and gap (bottom) of every vehicle over time, without (left) and with
    (right) the filter, from ``series_worst.csv``."""
    from collections import defaultdict

    from v2xplatoon.experiments.plots import plt, save_figure

    data: dict[str, dict[int, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for r in read_rows(csv_path):
        d = data[r["filter"]][int(r["vehicle"])]
        for key in ("t", "speed", "gap"):
            d[key].append(csv_float(r[key]))
    fig, axes = plt.subplots(2, 2, figsize=(10.0, 6.0), sharex=True, sharey="row")
    for c, (filt, title) in enumerate((("off", "without the filter"), ("on", "with the filter"))):
        for j, d in sorted(data[filt].items()):
            axes[0, c].plot(d["t"], d["speed"], lw=0.8, color=f"C{j}", label=f"vehicle {j}")
            if j > 0:
                axes[1, c].plot(d["t"], d["gap"], lw=0.8, color=f"C{j}")
        axes[0, c].set_title(title)
        axes[1, c].axhline(0.0, color="k", lw=0.5)  # gap 0 m: collision
        axes[1, c].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("speed [m/s]")
    axes[1, 0].set_ylabel("gap to predecessor [m]")
    axes[0, 0].legend(fontsize=7, loc="best")
    seed = f" seed {worst['seed']}" if worst["seed"] != "-" else ""
    fig.suptitle(
        f"Worst run: {worst['controller']}{seed}, {worst['platoon']} platoon, "
        f"{worst['scenario']}, {worst['channel']} channel"
    )
    return save_figure(fig, out)
