"""Vehicle 4 of the *linear* platoon against each SSDP's optimum (docs/references.md).

In the linear platoon every other follower runs clipped LQR(P4), so the optimum of
each vehicle-4 SSDP is known: exact LQR for P4, P5 and P6 (lqr-full for P5/P6) and the
optimal linear time-varying feedback for the partial-information SSDPs. Shared by
Table 6's linear-platoon rows and the ablation.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments.tables import markdown_table
from v2xplatoon.io import atomic_write_text, write_csv
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.stats import mean_interval

__all__ = [
    "VEHICLE4_SSDPS",
    "REFERENCE_FOR",
    "linear_references",
    "optimum_gap_rows",
    "optimum_returns",
    "gap_markdown",
    "gap_cell",
    "write_gap_table",
]

VEHICLE4_SSDPS = ("P4", "PF2", "PLF", "TPF", "TPLF", "P5", "P6")

REFERENCE_FOR = {"P5": "lqr-full", "P6": "lqr-full"}
"""The optimum per SSDP in the linear platoon: exact LQR for the full-state SSDPs; others
(P4 too): ``optimal-linear``, the optimal linear time-varying feedback on what the SSDP sees."""


def linear_references(
    spec: TrainSpec,
    ssdps: tuple[str, ...] = VEHICLE4_SSDPS,
    controller_for: Mapping[str, str] = REFERENCE_FOR,
) -> dict[str, np.ndarray]:
    """Per-episode returns of the optimal-control references in the linear platoon.

    Every other follower runs clipped LQR(P4); vehicle 4 runs ``controller_for``
    its SSDP (``optimal-linear`` otherwise). Keys: ``"{controller} ({ssdp}), linear
    platoon"``. Controllers that are not registered are skipped.
    """
    from v2xplatoon.control.registry import CONTROLLERS, make_task_controller
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    p = spec.platoon_params()
    out = {}
    for ssdp in ssdps:
        name = controller_for.get(ssdp, "optimal-linear")
        if name not in CONTROLLERS:
            continue
        task = make_task(
            "platoon", ssdp=ssdp, vehicle=spec.controlled, params=p, leader_std=spec.leader_std
        )
        ctrl = make_task_controller(name, task, spec.leader_std)
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        out[f"{name} ({ssdp}), linear platoon"] = res.returns
    return out


def optimum_gap_rows(
    row: str, drl: Mapping[str, np.ndarray], refs: Mapping[str, np.ndarray]
) -> list[dict[str, Any]]:
    """Gap rows of one run labelled ``row``: one per SSDP, plus the paired P5 - P4 row.

    ``drl[ssdp]`` is ``(seeds, episodes)``; ``refs[ssdp]`` the reference's ``(episodes,)``
    returns on the same test set.
    """
    out = []
    for ssdp, runs in drl.items():
        ref = float(refs[ssdp].mean())
        means = runs.mean(axis=1)
        gaps = 100.0 * (ref - means) / abs(ref)
        out.append(
            {
                "row": row,
                "ssdp": ssdp,
                "reference": REFERENCE_FOR.get(ssdp, "optimal-linear"),
                "reference_mean": ref,
                "gap_mean_pct": float(gaps.mean()),
                "gap_min_pct": float(gaps.min()),
                "gap_max_pct": float(gaps.max()),
                "worst_ratio": float(means.min() / ref),
                "seeds": int(runs.shape[0]),
            }
        )
    if "P4" in drl and "P5" in drl:
        diff = mean_interval((drl["P5"] - drl["P4"]).mean(axis=1))
        out.append(
            {
                "row": row,
                "ssdp": "P5-P4",
                "diff_mean": diff.mean,
                "diff_low": diff.low,
                "diff_high": diff.high,
                "half_width": (diff.high - diff.low) / 2,
                "seeds": diff.n,
            }
        )
    return out


def gap_markdown(
    title: str, rows: list[dict[str, Any]], labels: Mapping[str, str], note: str
) -> str:
    """A Markdown table of :func:`optimum_gap_rows` rows, one line per ``labels`` entry."""
    ssdps = sorted({r["ssdp"] for r in rows if r["ssdp"] != "P5-P4"}, key=_ssdp_order)
    head = [
        "row",
        *[f"{s} gap % (min..max)" for s in ssdps],
        "worst run / ref",
        "P5 - P4 [95 % CI]",
    ]
    lines = [f"# {title}", "", note, ""]
    table = []
    for name, label in labels.items():
        mine = {r["ssdp"]: r for r in rows if r["row"] == name}
        if not mine:
            continue
        cells = [label, *("" if s not in mine else gap_cell(mine[s]) for s in ssdps)]
        worst = [mine[s]["worst_ratio"] for s in ssdps if s in mine]
        cells.append(f"{max(worst):.3f}" if worst else "")
        d = mine.get("P5-P4")
        cells.append(
            ""
            if d is None
            else f"{d['diff_mean']:+.4f} [{d['diff_low']:+.4f}, {d['diff_high']:+.4f}]"
        )
        table.append(cells)
    return "\n".join([*lines, *markdown_table(head, table)]) + "\n"


def gap_cell(row: Mapping[str, Any]) -> str:
    """``mean (min..max)`` of a row's gaps over seeds [%]."""
    return f"{row['gap_mean_pct']:.2f} ({row['gap_min_pct']:.1f}..{row['gap_max_pct']:.1f})"


def write_gap_table(
    out: Path,
    stem: str,
    title: str,
    rows: list[dict[str, Any]],
    labels: Mapping[str, str],
    note: str,
) -> None:
    """``{stem}.md`` (:func:`gap_markdown`) and ``{stem}.csv`` (every field of ``rows``)."""
    atomic_write_text(out / f"{stem}.md", gap_markdown(title, rows, labels, note))
    columns = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("row", "ssdp"), k))
    write_csv(out / f"{stem}.csv", rows, columns)


def optimum_returns(spec: TrainSpec, ssdps: tuple[str, ...]) -> dict[str, np.ndarray]:
    """SSDP -> per-episode returns of its optimum in the linear platoon (every SSDP's
    controller must be registered)."""
    return dict(zip(ssdps, linear_references(spec, ssdps).values(), strict=True))


def _ssdp_order(s: str) -> int:
    return VEHICLE4_SSDPS.index(s) if s in VEHICLE4_SSDPS else len(VEHICLE4_SSDPS)
