"""Figures drawn from result files only (CSV in, PNG out), so any backend gives the same plot.

* Fig 4 - convergence: ``ssdp, run, episode, performance``
* Fig 4 per step - learning curves: ``ssdp, run, seed, step, episode, performance, lqr``
* Fig 5 - Q-value scatter: ``ssdp, run, k, q, return_to_go``
* Fig 6 - trajectory: ``ssdp, k, e_p, e_v, acc, u``
* Fig 7 - value of information: ``method, pm, pn, k, value, shuffled``
* channel - return against delivery ratio: ``channel.csv`` of ``reproduce channel``
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from v2xplatoon.io import read_rows  # noqa: E402

__all__ = [
    "fig4_convergence",
    "fig4_step_curves",
    "fig5_q_scatter",
    "fig6_trajectory",
    "fig7_kl",
    "fig_channel_return",
    "channel_focus",
    "save_figure",
]


def save_figure(
    fig: plt.Figure, out: str | Path, rect: tuple[float, float, float, float] | None = None
) -> Path:
    """Lay ``fig`` out (inside ``rect`` of the figure, e.g. to leave room for a legend), write
    it to ``out`` (PNG, 120 dpi) and close it; returns ``out``. Every figure of the package
    is saved through it."""
    out = Path(out)
    fig.tight_layout(rect=rect)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def fig4_convergence(csv_path: str | Path, out: str | Path) -> Path:
    """Mean test performance across runs vs training episodes, shaded ± one std across runs."""
    data: dict[str, dict[int, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in read_rows(csv_path):
        data[r["ssdp"]][int(r["episode"])][int(r["run"])] = float(r["performance"])
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for ssdp, by_ep in data.items():
        eps = np.array(sorted(by_ep))
        vals = [np.array(list(by_ep[e].values())) for e in eps]
        mean = np.array([v.mean() for v in vals])
        std = np.array([v.std(ddof=1) if v.size > 1 else 0.0 for v in vals])
        ax.plot(eps, mean, label=ssdp)
        ax.fill_between(eps, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("training episodes (first step k = 0; later steps trained)")
    ax.set_ylabel("performance (10 test episodes)")
    ax.set_title("Fig 4: convergence")
    ax.legend()
    return save_figure(fig, out)


def fig4_step_curves(csv_path: str | Path, out: str | Path) -> Path:
    """One panel per step ``k``: the gap of the return-to-go below clipped LQR's from the same
    states [%] against the step's training episodes, mean across runs per SSDP, ± one std."""
    data: dict[int, dict[str, dict[int, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for r in read_rows(csv_path):
        lqr = float(r["lqr"])
        gap = 100.0 * (lqr - float(r["performance"])) / abs(lqr)
        data[int(r["step"])][r["ssdp"]][int(r["episode"])].append(gap)
    steps = sorted(data)
    fig, axes = plt.subplots(1, len(steps), figsize=(3.6 * len(steps), 3.6), squeeze=False)
    for ax, k in zip(axes[0], steps, strict=True):
        for ssdp, by_ep in data[k].items():
            eps = np.array(sorted(by_ep))
            vals = [np.array(by_ep[e]) for e in eps]
            mean = np.array([v.mean() for v in vals])
            std = np.array([v.std(ddof=1) if v.size > 1 else 0.0 for v in vals])
            ax.plot(eps, mean, label=ssdp)
            ax.fill_between(eps, mean - std, mean + std, alpha=0.2)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"step k = {k}")
        ax.set_xlabel("training episodes of step k")
    axes[0][0].set_ylabel("gap below clipped LQR, return-to-go [%]")
    axes[0][-1].legend()
    return save_figure(fig, out)


def fig5_q_scatter(csv_path: str | Path, out: str | Path) -> Path:
    """Critic estimate Q_k(s_k, a_k) against the observed scaled return-to-go, per SSDP."""
    data: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for r in read_rows(csv_path):
        data[r["ssdp"]].append((float(r["return_to_go"]), float(r["q"])))
    fig, axes = plt.subplots(1, len(data), figsize=(4.0 * len(data), 3.8), squeeze=False)
    for ax, (ssdp, pts) in zip(axes[0], data.items(), strict=True):
        a = np.array(pts)
        ax.scatter(a[:, 0], a[:, 1], s=3, alpha=0.4)
        lo, hi = float(a.min()), float(a.max())
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_title(ssdp)
        ax.set_xlabel("observed return-to-go")
        ax.set_ylabel("critic Q_k(s_k, a_k)")
    fig.suptitle("Fig 5: Q-value estimates vs returns")
    return save_figure(fig, out)


def fig6_trajectory(csv_path: str | Path, out: str | Path) -> Path:
    """One test episode's e_p, e_v, acc, u per step for each SSDP."""
    data: dict[str, list[dict[str, str]]] = defaultdict(list)
    for r in read_rows(csv_path):
        data[r["ssdp"]].append(r)
    fig, axes = plt.subplots(4, 1, figsize=(6.4, 8.0), sharex=True)
    labels = {"e_p": "e_p [m]", "e_v": "e_v [m/s]", "acc": "acc [m/s²]", "u": "u [m/s²]"}
    for ssdp, rows in data.items():
        k = [int(r["k"]) for r in rows]
        for ax, (q, lab) in zip(axes, labels.items(), strict=True):
            ax.plot(k, [float(r[q]) for r in rows], label=ssdp)
            ax.set_ylabel(lab)
    axes[0].legend()
    axes[-1].set_xlabel("time step k")
    axes[0].set_title("Fig 6: one test episode")
    return save_figure(fig, out)


def fig7_kl(csv_path: str | Path, out: str | Path) -> Path:
    """eq38 per step for each Pm (solid) and its shuffled-data value (dotted); one panel per
    estimator."""
    data: dict[str, dict[str, list[tuple[int, float, float]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    pn = ""
    for r in read_rows(csv_path):
        data[r["method"]][r["pm"]].append((int(r["k"]), float(r["value"]), float(r["shuffled"])))
        pn = r["pn"]
    fig, axes = plt.subplots(1, len(data), figsize=(4.6 * len(data), 3.8), squeeze=False)
    for ax, (method, curves) in zip(axes[0], data.items(), strict=True):
        for i, (pm, pts) in enumerate(curves.items()):
            a = np.array(pts)
            color = f"C{i}"
            ax.plot(a[:, 0], np.where(np.isfinite(a[:, 1]), a[:, 1], np.nan), color=color, label=pm)
            ax.plot(a[:, 0], a[:, 2], color=color, ls=":", lw=1)
        ax.set_title(f"{method} (dotted: shuffled)")
        ax.set_xlabel("time step k")
        ax.set_ylabel(f"eq38 vs {pn} [nats]")
        ax.legend(fontsize=8)
    fig.suptitle("Fig 7: value of V2X information")
    return save_figure(fig, out)


def channel_focus(rows: list[dict[str, str]], pad: float = 0.15) -> tuple[float, float]:
    """``(low, high)`` of the channel figure's shared return axis: the 95 % intervals of
    the trained controllers and of the optimal-linear references, padded by ``pad`` of
    their span. The other references (LQR and CACC on held values) can be far below; they
    are listed as off-scale instead of squeezing the learned lines together."""
    focus = [r for r in rows if r["controller"].startswith(("FH-DDPG", "optimal-linear"))] or rows
    lo = min(float(r["ci_low"]) for r in focus)
    hi = max(float(r["ci_high"]) for r in focus)
    margin = pad * max(hi - lo, 1e-12)
    return lo - margin, hi + margin


def fig_channel_return(csv_path: str | Path, out: str | Path) -> Path:
    """Mean return against delivery ratio, one line per trained SSDP (dashed: with ages),
    one panel per delay; Gilbert-Elliott bursts as separate markers, references dotted.

    The panels share both axes; the return axis spans the trained controllers and the
    optimal-linear references (:func:`channel_focus`), and every point below it is named
    with its value at the panel's foot. The delay-aware rows (SSDPs with the own past inputs,
    the delay-optimal references), one point per delay, are left to ``channel.md``."""
    rows = [
        r
        for r in read_rows(csv_path)
        if "+act" not in r["ssdp"] and not r["controller"].startswith("delay-optimal")
    ]
    delays = sorted({int(r["delay"]) for r in rows})
    fig, axes = plt.subplots(
        1, len(delays), figsize=(3.9 * len(delays) + 2.2, 4.2), squeeze=False, sharey=True
    )
    low, high = channel_focus(rows)
    xs = [float(r["delivery"]) for r in rows]
    xlim = (max(xs) + 0.03, min(min(xs), 0.9) - 0.03)  # delivery falls to the right
    colours: dict[str, str] = {}
    legend: dict[str, Any] = {}
    for ax, d in zip(axes[0], delays, strict=True):
        mine = [r for r in rows if int(r["delay"]) == d]
        lines: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
        for r in mine:
            lines[(r["controller"], r["age"])].append(r)
        below: dict[str, list[float]] = defaultdict(list)
        for (name, age), pts in lines.items():
            ref = not name.startswith("FH-DDPG")
            for bursty in (False, True):
                sel = sorted(
                    (r for r in pts if (float(r["burst"]) != 1.0) == bursty),
                    key=lambda r: float(r["delivery"]),
                )
                if not sel:
                    continue
                x = [float(r["delivery"]) for r in sel]
                y = [float(r["mean"]) for r in sel]
                err = [
                    [yy - float(r["ci_low"]) for yy, r in zip(y, sel, strict=True)],
                    [float(r["ci_high"]) - yy for yy, r in zip(y, sel, strict=True)],
                ]
                style = {
                    "color": colours.get(name),
                    "linestyle": ":" if ref else ("--" if age == "on" else "-"),
                    "marker": "x" if bursty else ("s" if ref else "o"),
                    "alpha": 0.6 if ref else 1.0,
                }
                h = ax.errorbar(x, y, yerr=err, capsize=2, **style)
                colours.setdefault(name, h.lines[0].get_color())
                if not bursty:
                    legend.setdefault(name + (" +age" if age == "on" else ""), h)
                below[name] += [yy for yy in y if yy < low]
        notes = [
            f"{name}: {max(v):.3f}" + (f" to {min(v):.3f}" if len(v) > 1 else "")
            for name, v in below.items()
            if v
        ]
        if notes:
            ax.text(
                0.98,
                0.02,
                "below the axis:\n" + "\n".join(notes),
                transform=ax.transAxes,
                fontsize=6.5,
                va="bottom",
                ha="right",
                color="0.3",
            )
        ax.set_title(f"delay {d} steps")
        ax.set_xlabel("delivery ratio (x: bursts)")
        ax.set_xlim(*xlim)
        ax.set_ylim(low, high)
    axes[0][0].set_ylabel("mean return (vehicle 4)")
    fig.legend(list(legend.values()), list(legend), fontsize=7, loc="center right")
    return save_figure(fig, out, rect=(0.0, 0.0, 1.0 - 2.0 / fig.get_figwidth(), 1.0))
