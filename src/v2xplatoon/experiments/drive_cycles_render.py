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
    "DIVERGED",
    "all_diverged",
    "summary_csv_row",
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


DIVERGED = "diverged"
"""What a table prints instead of the numbers of a group whose every run diverged
(:func:`~v2xplatoon.sim.metrics.diverged`)."""


def csv_float(x: str) -> float:
    """A number of a CSV cell; ``""``, ``"nan"`` and :data:`DIVERGED` -> NaN."""
    return float(x) if x not in ("", "nan", DIVERGED) else math.nan


def all_diverged(row: Mapping[str, Any]) -> bool:
    """Whether every run of a summary row diverged (its ``diverged`` cell ``"k/n"``, k = n)."""
    done, _, runs = str(row.get("diverged", "0/0")).partition("/")
    return int(runs or 0) > 0 and done == runs


def summary_csv_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """A summary row for ``drive_cycles_summary.csv``: its numbers replaced by
    :data:`DIVERGED` when every run of the row diverged."""
    if not all_diverged(row):
        return dict(row)
    return {k: DIVERGED if isinstance(v, float) else v for k, v in row.items()}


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
    ("collided_runs", "platoons collided", "{}"),
    ("collided_followers", "followers collided", "{}"),
    ("diverged", "diverged runs", "{}"),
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
        gone = all_diverged(r)
        cells = [DIVERGED if gone and f != "{}" else _fmt(f, r[k]) for k, _, f in SUMMARY_HEADER]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ratio_text(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 100 else f"{x:.2g}"


def _gaussian_ratio(gauss: Sequence[Mapping[str, str]], name: str) -> float:
    mine = [csv_float(r["return_per_10s"]) for r in gauss if r["controller"] == name]
    ref = [csv_float(r["return_per_10s"]) for r in gauss if r["controller"] == "LQR"]
    return float(np.mean(mine) / np.mean(ref)) if mine and ref and np.mean(ref) else math.nan


def gaussian_diverged(row: Mapping[str, str]) -> bool:
    """Whether a ``gaussian.csv`` row diverged (judged on its return and smallest gap)."""
    from v2xplatoon.sim.metrics import diverged

    cells = {m: [[csv_float(row[m])]] for m in ("return_per_10s", "min_gap")}
    return bool(diverged(cells)[0])


TRAINING_DISTRIBUTION = "on its training distribution (Gaussian leader, 10-s episodes)"
"""What the Gaussian rows are to a controller trained behind the paper's leader."""


def _collided_text(row: Mapping[str, Any]) -> str:
    return f"{row['collided_runs']} platoons ({row['collided_followers']} followers)"


def _transfer_sentence(
    learned: str,
    by: Mapping[tuple[str, str], Mapping[str, Any]],
    profiles: Sequence[str],
    gauss: Sequence[Mapping[str, str]],
    where: str = TRAINING_DISTRIBUTION,
) -> str:
    """The reading's sentence on one learned controller against clipped LQR(P4); ``""``
    when the summary has no row of it beside LQR. ``where``: what ``gauss``'s episodes are
    to it."""
    mine = {p: by[(p, learned)] for p in profiles if (p, learned) in by and (p, "LQR") in by}
    if not mine:
        return ""
    g_rows = [r for r in gauss if r["controller"] == learned]
    g_gone = [r for r in g_rows if gaussian_diverged(r)]
    text = f"**{learned}**: "
    if g_gone:
        which = (
            "it diverged"
            if len(g_gone) == len(g_rows)
            else f"{len(g_gone)} of its {len(g_rows)} training seeds diverged"
        )
        episodes = sum(int(r["collided_episodes"]) for r in g_gone)
        text += f"{where} {which} (a gap below -100 m; {episodes} episodes with a collision); "
    elif math.isfinite(g := _gaussian_ratio(gauss, learned)):
        text += f"{where} the platoon costs {_ratio_text(g)} times clipped LQR(P4); "
    if all(all_diverged(r) for r in mine.values()):
        runs = ", ".join(f"{p} {r['diverged']}" for p, r in mine.items())
        return text + (
            f"it diverged on every profile ({runs} runs; docs/driving.md §5), so the tables "
            "print no numbers for it."
        )
    ratios: dict[str, float] = {}
    fails = []
    for prof, lr in mine.items():
        ref = by[(prof, "LQR")]["return_per_10s"]
        ratios[prof] = lr["return_per_10s"] / ref if ref else math.nan
        gone = not lr["diverged"].startswith("0/")
        crash = not lr["collided_runs"].startswith("0/")
        if gone or crash or not math.isfinite(ratios[prof]) or ratios[prof] > 2.0:
            fails.append(prof)
    finite = {k: v for k, v in ratios.items() if math.isfinite(v)}
    good = sorted(k for k, v in finite.items() if v <= 1.25)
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
    if not fails:
        return text + " It never collides and never costs more than twice LQR."

    def detail(p: str) -> str:
        r = by[(p, learned)]
        parts = [f"cost x{_ratio_text(ratios[p])}"] if math.isfinite(ratios[p]) else []
        if not r["diverged"].startswith("0/"):
            parts.append(f"diverged in {r['diverged']} runs")
        parts.append(
            f"collided in {_collided_text(r)} against LQR's {_collided_text(by[(p, 'LQR')])}"
        )
        if math.isfinite(r["min_gap"]):
            parts.append(f"min gap {_fmt('{:.2f}', r['min_gap'])} m")
        return f"{p} ({', '.join(parts)})"

    if len(fails) > 3:
        crashed = [p for p in fails if not mine[p]["collided_runs"].startswith("0/")]
        gaps = [mine[p]["min_gap"] for p in fails if math.isfinite(mine[p]["min_gap"])]
        return text + (
            f" It fails (more than twice LQR's cost, a collision or divergence) on {len(fails)} "
            f"of {len(ratios)} profiles ({', '.join(fails)})"
            + (
                "; collisions on " + ", ".join(f"{p} {_collided_text(mine[p])}" for p in crashed)
                if crashed
                else ""
            )
            + (f"; smallest gap {_fmt('{:.2f}', min(gaps))} m" if gaps else "")
            + "."
        )
    return (
        text
        + " It fails (more than twice LQR's cost, a collision or divergence) on "
        + "; ".join(detail(p) for p in fails)
        + "."
    )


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
    trained = (context or {}).get("trained_leader")
    for learned in ("FH-DDPG", "DDPG"):
        where = TRAINING_DISTRIBUTION
        if learned == "FH-DDPG" and trained is not None:  # DDPG trains behind the Gaussian
            where = f"on the paper's Gaussian test episodes (it trained behind `{trained}`)"
        text = _transfer_sentence(learned, by, profiles, gauss, where)
        if text:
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
            mine = [r for r in summary if r["controller"] == c and math.isfinite(r["min_speed"])]
            if not mine:
                continue
            worst = min(mine, key=lambda r: r["min_speed"])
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
    trained = ctx.get("trained_leader")  # None: the paper's Gaussian leader
    behind = "Gaussian-leader" if trained is None else f"`{trained}`"
    lines = [
        "# Drive cycles and manoeuvres: the whole platoon",
        "",
        f"Preset `{ctx['preset']}`; FH-DDPG policies of vehicles 1-5 (P4) from "
        f"`{ctx['platoon_dir']}` (relative to this folder when inside it), seeds "
        f"{ctx['seeds']}"
        + ("" if trained is None else f", trained behind the leader `{trained}`")
        + f", deployed as actor k* = {ctx['k_star']} at every step (chosen on "
        f"{ctx['k_episodes']} {behind} episodes of {ctx['k_horizon']} steps). One "
        "deterministic episode per profile"
        + (f", each profile cut to its first {seconds:g} s" if seconds else "")
        + "; the platoon starts in formation at the profile's first speed.",
        "",
        summary_markdown(summary),
        "",
        "return per 10 s = the five followers' scaled returns (eq13 x 5e-3) summed, per 100 "
        "steps, averaged over the FH-DDPG seeds; the other columns are the worst follower "
        "(and seed); mean e_p = a follower's spacing error averaged over the profile; "
        "platoons collided = runs (one platoon, one seed) in which some follower's gap "
        "reached 0 m / runs; followers collided = followers whose gap reached 0 m / "
        "followers run; diverged runs = runs in which a follower's spacing error exceeded "
        "100 m in magnitude, its gap fell below -100 m or a number was not finite "
        "(docs/driving.md §5): their numbers are left out of the other columns, which read "
        "`diverged` when every run diverged; "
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
            "## On the training distribution"
            if trained is None
            else "## On the paper's Gaussian test episodes",
            "",
            (
                "The whole platoon on the training runs' own test set (Gaussian leader, "
                if trained is None
                else f"The whole platoon, its FH-DDPG trained behind `{trained}`, on the "
                "paper's test set (Gaussian leader, "
            )
            + "the preset's K, the paper's start state); FH-DDPG with its time-indexed actors, "
            "LQR with finite-horizon gains; a row whose smallest gap fell below -100 m (or "
            "whose return is not finite) reads `diverged`.",
            "",
            "| controller | seed | return per 10 s (5 followers) | episodes with a collision "
            "| min gap [m] |",
            "|---|---|---:|---:|---:|",
        ]
        for r in gauss:
            gone = gaussian_diverged(r)
            ret = DIVERGED if gone else _fmt("{:.4f}", csv_float(r["return_per_10s"]))
            gap = DIVERGED if gone else _fmt("{:.2f}", csv_float(r["min_gap"]))
            lines.append(
                f"| {r['controller']} | {r['seed']} | {ret} | {r['collided_episodes']} | {gap} |"
            )
    lines += [
        "",
        f"## Choice of k* ({behind} episodes, mean over seeds)",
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
