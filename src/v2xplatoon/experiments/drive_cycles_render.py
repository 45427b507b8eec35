"""What ``reproduce drive-cycles`` writes, as text: CSV rows of the series, the Markdown
tables, the reading's sentences and the series figure.

Everything here is a pure function of the experiment's data (rows read back from its
files); :mod:`v2xplatoon.experiments.drive_cycles` computes that data and writes the files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.io import read_rows
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Trajectory

__all__ = [
    "CONTROLLER_ORDER",
    "SERIES_COLUMNS",
    "SUMMARY_HEADER",
    "csv_float",
    "series_rows",
    "summary_markdown",
    "reading",
    "drive_cycles_markdown",
    "fig_drive_series",
]

CONTROLLER_ORDER = ("FH-DDPG", "DDPG", "LQR", "MPC", "CACC")
"""The order of the controllers in the tables and figures."""
SERIES_COLUMNS = ("controller", "vehicle", "t", "speed", "gap", "spacing_error")
"""Columns of ``series_<profile>.csv``."""


def csv_float(x: str) -> float:
    """A number of a CSV cell; ``""`` and ``"nan"`` -> NaN."""
    return float(x) if x not in ("", "nan") else math.nan


def series_rows(
    traj: Trajectory, params: PlatoonParams, controller: str, stride: int
) -> list[dict[str, Any]]:
    """The ``series_<profile>.csv`` rows (:data:`SERIES_COLUMNS`) of one episode of ``traj``:
    speed, gap and spacing error of every vehicle at every ``stride``-th step."""
    from v2xplatoon.sim.metrics import gap_series

    gap = gap_series(traj, params)[::stride, 0]
    rows = []
    steps = np.arange(traj.velocity.shape[0])[::stride]
    for j in range(params.n_vehicles):
        v = traj.velocity[::stride, 0, j]
        e = traj.spacing_error[::stride, 0, j]
        for i, k in enumerate(steps):
            rows.append(
                {
                    "controller": controller,
                    "vehicle": j,
                    "t": round(float(k * params.dt), 6),
                    "speed": f"{v[i]:.4f}",
                    "gap": "" if j == 0 else f"{gap[i, j - 1]:.4f}",
                    "spacing_error": "" if j == 0 else f"{e[i]:.4f}",
                }
            )
    return rows


SUMMARY_HEADER = (
    ("profile", "profile", "{}"),
    ("controller", "controller", "{}"),
    ("return_per_10s", "return per 10 s (5 followers)", "{:.4f}"),
    ("spacing_offset", "max abs mean e_p [m]", "{:.3f}"),
    ("spacing_rms", "RMS e_p [m]", "{:.3f}"),
    ("spacing_max", "max abs e_p [m]", "{:.3f}"),
    ("min_gap", "min gap [m]", "{:.2f}"),
    ("min_time_gap", "min time gap [s]", "{:.2f}"),
    ("collisions", "collided", "{}"),
    ("jerk_max", "max jerk [m/s^3]", "{:.2f}"),
    ("min_speed", "min speed [m/s]", "{:.2f}"),
    ("error_amplification", "max e_p ratio", "{:.2f}"),
    ("acc_amplification", "max acc ratio", "{:.2f}"),
)


def _fmt(fmt: str, value: Any) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞" if value > 0 else "−∞"
    if isinstance(value, float) and abs(value) >= 1e4:
        return f"{value:.3g}"
    return fmt.format(value)


def summary_markdown(summary: Sequence[Mapping[str, Any]]) -> str:
    """The summary rows as a Markdown table."""
    lines = [
        "| " + " | ".join(h for _, h, _ in SUMMARY_HEADER) + " |",
        "|" + "|".join("---" if i < 2 else "---:" for i in range(len(SUMMARY_HEADER))) + "|",
    ]
    for r in summary:
        lines.append("| " + " | ".join(_fmt(f, r[k]) for k, _, f in SUMMARY_HEADER) + " |")
    return "\n".join(lines)


def _ratio_text(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 100 else f"{x:.2g}"


def _gaussian_ratio(gauss: Sequence[Mapping[str, str]], name: str) -> float:
    mine = [csv_float(r["return_per_10s"]) for r in gauss if r["controller"] == name]
    ref = [csv_float(r["return_per_10s"]) for r in gauss if r["controller"] == "LQR"]
    return float(np.mean(mine) / np.mean(ref)) if mine and ref and np.mean(ref) else math.nan


def reading(
    summary: Sequence[Mapping[str, Any]],
    leader: Sequence[Mapping[str, str]],
    gauss: Sequence[Mapping[str, str]] = (),
    context: Mapping[str, Any] | None = None,
) -> list[str]:
    """Sentences answering: do the learned controllers transfer, and where do they fail?

    ``gauss``: the rows of ``gaussian.csv`` (the training distribution), the baseline of
    the transfer question.
    """
    by = {(r["profile"], r["controller"]): r for r in summary}
    profiles = list(dict.fromkeys(r["profile"] for r in summary))
    out = []
    for learned in ("FH-DDPG", "DDPG"):
        ratios, fails = {}, []
        for prof in profiles:
            lr, ref = by.get((prof, learned)), by.get((prof, "LQR"))
            if lr is None or ref is None:
                continue
            ratio = (
                lr["return_per_10s"] / ref["return_per_10s"] if ref["return_per_10s"] else math.nan
            )
            ratios[prof] = ratio
            if not lr["collisions"].startswith("0/") or not math.isfinite(ratio) or ratio > 2.0:
                fails.append(prof)
        if not ratios:
            continue
        finite = {k: v for k, v in ratios.items() if math.isfinite(v)}
        good = sorted(k for k, v in finite.items() if v <= 1.25)
        g = _gaussian_ratio(gauss, learned)
        text = f"**{learned}**: " + (
            f"on its training distribution (Gaussian leader, 10-s episodes) the platoon costs "
            f"{_ratio_text(g)} times clipped LQR(P4); "
            if math.isfinite(g)
            else ""
        )
        text += (
            f"on the profiles {_ratio_text(min(finite.values()))}–"
            f"{_ratio_text(max(finite.values()))} times clipped stationary LQR(P4)"
            if finite
            else "no finite cost on the profiles"
        )
        text += (
            f"; within 25 % of LQR on {len(good)} of {len(ratios)} profiles"
            + (f" ({', '.join(good)})" if good else "")
            + "."
        )
        if len(fails) > 3:
            worst_gap = min(by[(p, learned)]["min_gap"] for p in fails)
            text += (
                f" It fails (more than twice LQR's cost or a collision) on {len(fails)} of "
                f"{len(ratios)} profiles ({', '.join(fails)}); collisions on "
                + ", ".join(
                    f"{p} {by[(p, learned)]['collisions']}"
                    for p in fails
                    if not by[(p, learned)]["collisions"].startswith("0/")
                )
                + f"; smallest gap {_fmt('{:.2f}', worst_gap)} m."
            )
        elif fails:
            detail = [
                f"{p} (cost x{_ratio_text(ratios[p])}, collided {by[(p, learned)]['collisions']}"
                f" against LQR's {by[(p, 'LQR')]['collisions']}, min gap "
                f"{_fmt('{:.2f}', by[(p, learned)]['min_gap'])} m)"
                for p in fails
            ]
            text += (
                " It fails (more than twice LQR's cost or a collision) on "
                + "; ".join(detail)
                + "."
            )
        else:
            text += " It never collides and never costs more than twice LQR."
        out.append(text)
    offsets = {
        c: max((r["spacing_offset"] for r in summary if r["controller"] == c), default=math.nan)
        for c in ("FH-DDPG", "LQR", "MPC", "CACC")
    }
    if math.isfinite(offsets["FH-DDPG"]):
        refs = ", ".join(f"{c} {v:.3f} m" for c, v in offsets.items() if c != "FH-DDPG")
        eq = (context or {}).get("equilibrium_input_max")
        out.append(
            "Steady offsets: the largest mean spacing error of a follower over a whole profile "
            f"is {offsets['FH-DDPG']:.3f} m under FH-DDPG ({refs})"
            + (
                f"; in formation (zero errors and accelerations) actor k* commands up to "
                f"{eq:.2f} m/s², so each learned follower settles where its spacing error "
                "balances that bias"
                if eq is not None
                else ""
            )
            + "."
        )
    for learned in ("FH-DDPG", "DDPG"):
        amp = [
            (p, by[(p, learned)]["acc_amplification"])
            for p in profiles
            if (p, learned) in by and by[(p, learned)]["acc_amplification"] > 1.0 + 1e-3
        ]
        ref_amp = [
            p for p in profiles if (p, "LQR") in by and by[(p, "LQR")]["acc_amplification"] > 1.001
        ]
        if amp:
            out.append(
                f"String stability: under {learned} some follower amplifies its predecessor's "
                f"acceleration (l2 ratio > 1) on {len(amp)} of {len(profiles)} profiles (largest "
                f"{max(a for _, a in amp):.2f} on {max(amp, key=lambda x: x[1])[0]}); clipped "
                f"LQR does on {len(ref_amp)}."
            )
    neg = sorted({r["profile"] for r in summary if r["min_speed"] < -1e-6})
    if neg:
        ctrls = list(dict.fromkeys(r["controller"] for r in summary))
        lowest = []
        for c in ctrls:
            worst = min((r for r in summary if r["controller"] == c), key=lambda r: r["min_speed"])
            if worst["min_speed"] < -1e-6:
                lowest.append(f"{c} {_fmt('{:.2f}', worst['min_speed'])} m/s ({worst['profile']})")
        out.append(
            "Speeds below 0 m/s (the model of eq2-eq4 has no standstill constraint, so a "
            f"follower that comes too close at a stop reverses) occur on {', '.join(neg)}; "
            f"lowest speed per controller: {'; '.join(lowest)}. A real vehicle would hold at "
            "0 m/s instead (docs/driving.md §3)."
        )
    clipped = [r for r in leader if csv_float(r["clipped_fraction"]) > 0]
    if clipped:
        parts = [
            f"{r['profile']} {100 * csv_float(r['clipped_fraction']):.1f} % of steps "
            f"(leader speed error max {csv_float(r['speed_error_max']):.2f} m/s)"
            for r in clipped
        ]
        out.append("The leader's input hit the ±2.6 m/s² bound on " + ", ".join(parts) + ".")
    return out


def drive_cycles_markdown(
    summary: Sequence[Mapping[str, Any]],
    leader: Sequence[Mapping[str, str]],
    gauss: Sequence[Mapping[str, str]],
    ctx: Mapping[str, Any],
    timings: Mapping[str, float],
) -> str:
    """The text of ``drive_cycles.md``: the summary table, the reading, the leader inputs,
    the training-distribution table and the choice of k*.

    ``summary``: :func:`~v2xplatoon.experiments.drive_cycles.summarise` rows; ``leader``,
    ``gauss``: the rows of ``leader_profiles.csv`` and ``gaussian.csv``; ``ctx``: the
    ``drive_cycles.json`` record; ``timings``: ``timings.json`` [s].
    """
    seconds = ctx["profile_seconds"]
    lines = [
        "# Drive cycles and manoeuvres: the whole platoon",
        "",
        f"Preset `{ctx['preset']}`; FH-DDPG policies of vehicles 1-5 (P4) from "
        f"`{ctx['platoon_dir']}` (relative to this folder when inside it), seeds "
        f"{ctx['seeds']}, deployed as actor k* = "
        f"{ctx['k_star']} at every step (chosen on {ctx['k_episodes']} Gaussian-leader "
        f"episodes of {ctx['k_horizon']} steps). One deterministic episode per profile"
        + (f", each profile cut to its first {seconds:g} s" if seconds else "")
        + "; the platoon starts in formation at the profile's first speed.",
        "",
        summary_markdown(summary),
        "",
        "return per 10 s = the five followers' scaled returns (eq13 x 5e-3) summed, per 100 "
        "steps, averaged over the FH-DDPG seeds; the other columns are the worst follower "
        "(and seed); mean e_p = a follower's spacing error averaged over the profile; "
        "collided = followers whose gap reached 0 m / followers run; "
        "e_p ratio = ||e_p,i|| / ||e_p,i-1||, acc ratio = ||acc_i|| / ||acc_i-1|| (l2 over "
        "time, from the leader on); min time gap over speeds >= 1 m/s.",
        "",
        "## Reading",
        "",
        *[f"* {s}" for s in reading(summary, leader, gauss, ctx)],
        "",
        "## Leader inputs derived from the profiles",
        "",
        "| profile | steps | clipped steps [%] | clipped amount [m/s] | peak raw input [m/s^2] "
        "| leader speed error RMS [m/s] | max [m/s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in leader:
        lines.append(
            f"| {r['profile']} | {r['steps']} | {100 * csv_float(r['clipped_fraction']):.1f} | "
            f"{csv_float(r['clipped_amount']):.2f} | {csv_float(r['raw_input_peak']):.2f} | "
            f"{csv_float(r['speed_error_rms']):.3f} | {csv_float(r['speed_error_max']):.3f} |"
        )
    if gauss:
        lines += [
            "",
            "## On the training distribution",
            "",
            "The whole platoon on the training runs' own test set (Gaussian leader, "
            "the preset's K, the paper's start state); FH-DDPG with its time-indexed actors, "
            "LQR with finite-horizon gains.",
            "",
            "| controller | seed | return per 10 s (5 followers) | episodes with a collision "
            "| min gap [m] |",
            "|---|---|---:|---:|---:|",
        ]
        for r in gauss:
            lines.append(
                f"| {r['controller']} | {r['seed']} | "
                f"{_fmt('{:.4f}', csv_float(r['return_per_10s']))} "
                f"| {r['collided_episodes']} | {_fmt('{:.2f}', csv_float(r['min_gap']))} |"
            )
    lines += [
        "",
        "## Choice of k* (Gaussian-leader episodes, mean over seeds)",
        "",
        "| k | platoon return per 10 s |",
        "|---:|---:|",
    ]
    for k, v in sorted(ctx["k_mean"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {k} | {_fmt('{:.4f}', float(v))} |")
    lines += [
        "",
        "Wall times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ".",
        "",
    ]
    return "\n".join(lines)


def fig_drive_series(csv_path: str | Path, out: str | Path, title: str) -> Path:
    """Speed, gap and spacing error over time per vehicle (rows), one column per controller,
    drawn from a ``series_<profile>.csv`` file."""
    from collections import defaultdict

    from v2xplatoon.experiments.plots import plt, save_figure

    data: dict[str, dict[int, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for r in read_rows(csv_path):
        d = data[r["controller"]][int(r["vehicle"])]
        for key in ("t", "speed", "gap", "spacing_error"):
            d[key].append(csv_float(r[key]))
    ctrls = [c for c in CONTROLLER_ORDER if c in data] + [
        c for c in data if c not in CONTROLLER_ORDER
    ]
    # y scales per panel: a diverging controller would flatten every other column
    fig, axes = plt.subplots(3, len(ctrls), figsize=(3.2 * len(ctrls), 7.0), sharex=True)
    axes = np.atleast_2d(axes).reshape(3, len(ctrls))
    labels = ("speed [m/s]", "gap [m]", "spacing error e_p [m]")
    for c, ctrl in enumerate(ctrls):
        for j, d in sorted(data[ctrl].items()):
            t = np.array(d["t"])
            axes[0, c].plot(t, d["speed"], lw=0.8, label=f"vehicle {j}")
            if j > 0:
                axes[1, c].plot(t, d["gap"], lw=0.8, color=f"C{j}")
                axes[2, c].plot(t, d["spacing_error"], lw=0.8, color=f"C{j}")
        axes[0, c].set_title(ctrl)
        axes[1, c].axhline(0.0, color="k", lw=0.5)  # gap 0 m: collision
        axes[2, c].set_xlabel("t [s]")
    for row, label in enumerate(labels):
        axes[row, 0].set_ylabel(label)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{title}: the whole platoon (vehicle 0 leads)")
    return save_figure(fig, out)
