"""What ``reproduce channel`` writes, as text: the Markdown tables of ``channel.md`` and
``string_stability.md`` and the reading's sentences.

Pure functions of the experiment's rows; :mod:`v2xplatoon.experiments.channel_exp`
computes them and writes the files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from v2xplatoon.stats import mean_interval

__all__ = [
    "CHANNEL_COLUMNS",
    "FALLBACK_COLUMNS",
    "HISTORY_COLUMNS",
    "channel_markdown",
    "fallback_markdown",
    "history_markdown",
    "readings",
    "seeds_markdown",
    "string_stability_markdown",
]

CHANNEL_COLUMNS = (
    "channel",
    "delivery",
    "delay",
    "burst",
    "controller",
    "ssdp",
    "age",
    "runs",
    "mean",
    "ci_low",
    "ci_high",
    "diff_p1",
    "diff_low",
    "diff_high",
    "min_gap_vehicle",
    "collisions_vehicle",
    "min_gap",
    "collisions",
    "exact",
)
"""Columns of ``channel.csv``."""

FALLBACK_COLUMNS = (
    *CHANNEL_COLUMNS[:7],  # the grid point and the controller, as in channel.csv
    "onboard",
    "runs",
    "hold_mean",
    "mean",
    "ci_low",
    "ci_high",
    "diff_hold",
    "diff_low",
    "diff_high",
    "onboard_fraction",
    "switches",
    "min_gap_vehicle_hold",
    "collisions_vehicle_hold",
    "min_gap_vehicle",
    "collisions_vehicle",
    "collisions",
)
"""Columns of ``fallback.csv``: ``mean`` (with ``ci_*``) is the fallback's, ``diff_hold``
the paired difference fallback - hold-last-value; safety of vehicle 4 for both."""

HISTORY_COLUMNS = (
    *CHANNEL_COLUMNS[:4],
    "ssdp",
    "history",
    "runs",
    "learned",
    "learned_low",
    "learned_high",
    "seeds_low",
    "seeds_high",
    "per_seed",
    "exact",
    "deployed",
    "deployed_low",
    "deployed_high",
)
"""Columns of ``history.csv``: with the own last ``history`` inputs minus without, learned
(paired on the episodes; ``seeds_*``: across seeds) and at the optimum (``exact``:
unclipped expectation; ``deployed``: clipped, paired on the episodes)."""


def history_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The delay-aware section of ``channel.md`` (``rows``: ``history.csv`` rows)."""
    lines = [
        "## Own past inputs under a fixed delay",
        "",
        "On a fixed delay of d steps without loss, each SSDP with the vehicle's own last d "
        "inputs (`+act<d>`) minus the same SSDP without them. Learned: FH-DDPG's "
        "seed-averaged returns paired on the test episodes (95 % CI), and the 95 % "
        "t-interval of the per-seed differences across seeds. Optimum: the exact optimal "
        "linear feedback under the delay (docs/channel.md §7), its exact expected gain "
        "(unclipped) and its clipped gain paired on the test episodes.",
        "",
        "| delay | SSDP | runs | learned [95 % CI] | across seeds [95 % CI] "
        "| optimum, exact | optimum, test episodes [95 % CI] |",
        "|---:|---|---:|---|---|---:|---|",
    ]
    for r in rows:
        seeds = (
            ""
            if r["seeds_low"] == ""
            else f"[{float(r['seeds_low']):+.5f}, {float(r['seeds_high']):+.5f}]"
        )
        lines.append(
            f"| {int(r['delay'])} | {r['ssdp']}+act{int(r['history'])} − {r['ssdp']} "
            f"| {r['runs']} | {float(r['learned']):+.5f} [{float(r['learned_low']):+.5f}, "
            f"{float(r['learned_high']):+.5f}] | {seeds} | {float(r['exact']):+.6f} "
            f"| {float(r['deployed']):+.6f} [{float(r['deployed_low']):+.6f}, "
            f"{float(r['deployed_high']):+.6f}] |"
        )
    return "\n".join(lines) + "\n"


def seeds_markdown(seed_rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The per-seed differences as lines of Markdown: one row per channel, SSDP and age."""
    if not seed_rows:
        return []
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for r in seed_rows:
        groups.setdefault((str(r["channel"]), str(r["ssdp"]), str(r["age"])), []).append(r)
    diffs = [float(r["diff_p1"]) for r in seed_rows]
    negative = sum(d < 0 for d in diffs)
    lines = [
        "## Per seed",
        "",
        "Pm − P1 of each seed's run against P1's run of the same seed (same test episodes), "
        "with the 95 % t-interval across runs: "
        f"{len(diffs)} differences, {negative} of them negative.",
        "",
        "| channel | SSDP | age | Pm − P1 per seed | range | across runs [95 % CI] |",
        "|---|---|---|---|---:|---|",
    ]
    for (channel, ssdp, age), rs in groups.items():
        vals = [float(r["diff_p1"]) for r in sorted(rs, key=lambda r: int(r["seed"]))]
        per = ", ".join(f"{v:+.4f}" for v in vals)
        runs = str(mean_interval(vals)) if len(vals) > 1 else ""
        lines.append(
            f"| {channel} | {ssdp} | {age} | {per} | {max(vals) - min(vals):.4f} | {runs} |"
        )
    return [*lines, ""]


def _quality(row: Mapping[str, Any]) -> str:
    burst = f", bursts {float(row['burst']):g}" if float(row["burst"]) != 1.0 else ""
    return f"delivery {float(row['delivery']):g}, delay {int(row['delay'])}{burst}"


def readings(rows: Sequence[Mapping[str, Any]], ssdp_order: Sequence[str]) -> list[str]:
    """The answer in words: for each trained SSDP (with and without ages), from which channel
    quality on its information stops paying over P1 (the paired 95 % interval of Pm - P1
    no longer above 0), along delivery at delay 0 and along delay at full delivery.

    ``rows``: the ``channel.csv`` rows; ``ssdp_order``: the trained SSDPs (without age
    suffix) in the order the sentences take them.
    """
    out = []
    drl = [
        r
        for r in rows
        if str(r["controller"]).startswith("FH-DDPG")
        and r["ssdp"] != "P1"
        and "+act" not in str(r["ssdp"])  # one delay each: history_markdown reads them
    ]
    keys = sorted(
        {(r["ssdp"], r["age"]) for r in drl}, key=lambda k: (list(ssdp_order).index(k[0]), k[1])
    )
    for ssdp, age in keys:
        mine = [r for r in drl if (r["ssdp"], r["age"]) == (ssdp, age) and r["diff_low"] != ""]
        label = f"{ssdp}{' with ages' if age == 'on' else ''}"
        parts = []
        for axis, sel, order in (
            ("delivery", lambda r: int(r["delay"]) == 0 and float(r["burst"]) == 1.0, -1),
            ("delay", lambda r: float(r["delivery"]) == 1.0, 1),
        ):
            line = sorted((r for r in mine if sel(r)), key=lambda r: order * float(r[axis]))
            if len(line) < 2 and axis == "delay":
                continue
            pays = [float(r["diff_low"]) > 0 for r in line]
            if not line:
                continue
            if all(pays):
                parts.append(f"pays at every {axis} tried ({_span(line, axis)})")
            elif not any(pays):
                parts.append(f"does not pay at any {axis} tried ({_span(line, axis)})")
            else:
                first = line[pays.index(False)]
                parts.append(
                    f"stops paying from {axis} {float(first[axis]):g} on "
                    f"(Pm - P1 = {float(first['diff_p1']):+.4f} "
                    f"[{float(first['diff_low']):+.4f}, {float(first['diff_high']):+.4f}])"
                )
        bursty = [r for r in mine if float(r["burst"]) != 1.0]
        for r in bursty:
            verdict = "pays" if float(r["diff_low"]) > 0 else "does not pay"
            parts.append(f"{verdict} under {_quality(r)}")
        out.append(f"- **{label}**: " + "; ".join(parts) + ".")
    return out


def _span(line: Sequence[Mapping[str, Any]], axis: str) -> str:
    vals = [float(r[axis]) for r in line]
    return ", ".join(f"{v:g}" for v in vals)


def channel_markdown(
    rows: Sequence[Mapping[str, Any]],
    preset_name: str,
    ssdp_order: Sequence[str],
    seed_rows: Sequence[Mapping[str, Any]] = (),
) -> str:
    """The text of ``channel.md``: the table of every row, the reading (:func:`readings`)
    and the per-seed differences (:func:`seeds_markdown`)."""
    head = (
        "| delivery | delay | burst | controller | age | runs | mean return [95 % CI] "
        "| Pm − P1 [95 % CI] | min gap v4 / all [m] | collisions v4 / all | exact |"
    )
    lines = [
        f"# Value of V2X information under a channel (preset `{preset_name}`)",
        "",
        "Vehicle 4 of the paper's platoon; every vehicle's V2X fields go through the "
        "channel, the other followers run clipped LQR(P4) on what they receive. Means over "
        "the test episodes of the seed-averaged return; Pm − P1 is paired on the episodes "
        "with P1 of the same kind (FH-DDPG with FH-DDPG P1, optimal-linear with "
        "optimal-linear (P1), delay-optimal linear with delay-optimal linear (P1), the other "
        "references with LQR (P1)); optimal-linear is the exact optimum over linear feedback "
        "for the perfect channel, deployed unchanged, delay-optimal linear the exact optimum "
        "under the channel's fixed delay (`+act<d>`: with the own last d inputs). "
        "min gap [m] and collided episodes of vehicle 4 / of any follower, over every run; "
        "**collides** marks a row where vehicle 4 or a follower collided. exact: the "
        "expected return of unclipped LQR(P4) and of the unclipped delay-optimal linear "
        "feedback under a fixed delay without loss (docs/channel.md §7).",
        "",
        head,
        "|---:|---:|---:|---|---|---:|---|---|---|---|---:|",
    ]
    for r in rows:
        diff = (
            ""
            if r["diff_p1"] == ""
            else f"{float(r['diff_p1']):+.4f} [{float(r['diff_low']):+.4f}, "
            f"{float(r['diff_high']):+.4f}]"
        )
        coll = int(r["collisions"])
        gap = f"{float(r['min_gap_vehicle']):.2f} / {float(r['min_gap']):.2f}"
        colls = f"{int(r['collisions_vehicle'])} / {coll}"
        name = f"{r['controller']}" + (" **collides**" if coll else "")
        exact = "" if r.get("exact", "") == "" else f"{float(r['exact']):.4f}"
        lines.append(
            f"| {float(r['delivery']):g} | {int(r['delay'])} | {float(r['burst']):g} | {name} "
            f"| {r['age']} | {r['runs']} | {float(r['mean']):.4f} [{float(r['ci_low']):.4f}, "
            f"{float(r['ci_high']):.4f}] | {diff} | {gap} | {colls} | {exact} |"
        )
    lines += [
        "",
        "## Reading",
        "",
        "From which channel quality on does each SSDP's information stop paying over P1 "
        "(FH-DDPG, paired 95 % interval of Pm − P1 no longer above 0)?",
        "",
        *readings(rows, ssdp_order),
        "",
    ]
    if not any(r["age"] == "on" for r in rows):
        lines += ["No age variant in this grid.", ""]
    lines += seeds_markdown(seed_rows)
    return "\n".join(lines)


def string_stability_markdown(
    rows: Sequence[Mapping[str, Any]], dt: float, delays: Sequence[int], vehicles: Sequence[int]
) -> str:
    """The text of ``string_stability.md``: one row per delay, one column per follower
    (``rows``: ``string_stability.csv`` rows; ``dt``: the step [s])."""
    head = "| delay [steps] | delay [s] | " + " | ".join(
        f"vehicle {i}: peak / h_min [s]" for i in vehicles
    )
    lines = [
        "# Classical PF CACC with a delayed feed-forward: string stability",
        "",
        "Peak of |U_i / U_{i-1}| (Ploeg et al. 2011 gains, continuous time, the feed-forward "
        "u_{i-1} delayed) at the platoon's time headway, and the smallest time headway whose "
        "peak is <= 1 (docs/channel.md §7).",
        "",
        head + " |",
        "|---:|---:|" + "---|" * len(vehicles),
    ]
    for d in delays:
        cells = []
        for i in vehicles:
            r = next(x for x in rows if x["delay"] == d and x["vehicle"] == i)
            cells.append(f"{r['peak']:.4f} / {r['min_time_gap']:.3f}")
        lines.append(f"| {d} | {d * dt:g} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def fallback_markdown(rows: Sequence[Mapping[str, Any]], config: Any) -> str:
    """The fallback section of ``channel.md``: one row per channel, controller and on-board
    law (``rows``: ``fallback.csv`` rows; ``config``: the FallbackConfig compared)."""
    lines = [
        "## Fallback to on-board control under loss bursts",
        "",
        f"Vehicle 4 switches to an on-board law while a V2X message it reads is older than "
        f"{config.age} steps and back after {config.back} fresh step(s) (docs/channel.md "
        "§10), against hold-last-value on the same test episodes (evaluation only: the runs "
        "above, FH-DDPG falling back to the P1 run of its seed). Fallback − hold with a 95 % "
        "interval; on board: share of decisions; min gap and collided episodes of vehicle 4.",
        "",
        "| channel | controller | age | on board | hold | fallback | fallback − hold "
        "| on board [%] | switches | min gap hold [m] | min gap fallback [m] | collisions "
        "hold / fallback |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mark = " **collides**" if int(r["collisions_vehicle"]) else ""
        lines.append(
            f"| {r['channel']} | {r['controller']} | {r['age']} | {r['onboard']} | "
            f"{float(r['hold_mean']):.4f} | {float(r['mean']):.4f} | "
            f"{float(r['diff_hold']):+.4f} [{float(r['diff_low']):+.4f}, "
            f"{float(r['diff_high']):+.4f}] | {100 * float(r['onboard_fraction']):.1f} | "
            f"{float(r['switches']):.2f} | {float(r['min_gap_vehicle_hold']):.2f} | "
            f"{float(r['min_gap_vehicle']):.2f} | {r['collisions_vehicle_hold']} / "
            f"{r['collisions_vehicle']}{mark} |"
        )
    return "\n".join(lines) + "\n"
