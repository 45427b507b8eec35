"""``v2xplatoon theorems``: Lemmas 1-3 under optimal(-linear) policies, and DRL gaps.

The lemma checks come from :func:`v2xplatoon.control.theorems.check_theorems`.
With a results folder, every trained member found under it is compared, on
its own common test set, with the best available reference for its SSDP:
the better (in Monte Carlo) of clipped LQR and the exact optimal(-linear)
controller; behind trained (nonlinear) predecessors only clipped LQR applies.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from v2xplatoon.runs.folder import CONFIG, EVAL_SUMMARY, RunFolder, finished_runs

__all__ = ["drl_gaps", "gaps_markdown", "EXACT_NOTE"]

EXACT_NOTE = (
    "exact = expected return of the linear closed loop without input clipping (covariance "
    "propagation); Monte Carlo = the clipped simulator on common test episodes. In the "
    "two-vehicle case the first unclipped LQR input is about 14 m/s^2, far beyond the 2.6 "
    "bound, so there the two differ in level; the orderings are what the lemmas claim."
)


def drl_gaps(results: str | Path) -> list[dict[str, Any]]:
    """Gap of every finished member under ``results`` to its reference (paired, 95 % CI)."""
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.control.theorems import reference_controller, reference_gap
    from v2xplatoon.runs.spec import read_spec
    from v2xplatoon.sim.evaluation import evaluate_task

    root = Path(results)
    runs = finished_runs(root)
    if not runs:
        raise ValueError(
            f"theorems: no finished run folders ({CONFIG} + {EVAL_SUMMARY}) under {root}"
        )
    rows = []
    for run in runs:
        spec = read_spec(run)
        for (ssdp, seed), drl in RunFolder(run).read_eval_returns().items():
            task = spec.task(ssdp, seed)
            p, i = task.params, task.vehicle
            candidates = {"lqr": lqr_controller(p, i, ssdp)}
            if not spec.others:
                ctrl, kind = reference_controller(
                    p, i, ssdp, dict(task.controllers), spec.leader_std
                )
                candidates[kind] = ctrl
            best_name, best = "", None
            for name, ctrl in candidates.items():
                res = evaluate_task(task, ctrl, drl.size, spec.eval_seed)
                if best is None or res.returns.mean() > best.mean():
                    best_name, best = name, res.returns
            assert best is not None
            gap = reference_gap(drl, best)
            rows.append(
                {
                    "run": str(run.relative_to(root)),
                    "ssdp": ssdp,
                    "seed": seed,
                    "vehicle": i,
                    "reference_controller": best_name,
                    "trained_predecessors": bool(spec.others),
                    **gap.to_dict(),
                }
            )
    return rows


def gaps_markdown(rows: list[dict[str, Any]]) -> str:
    """The gaps as a Markdown table."""
    lines = [
        "| run | SSDP | seed | reference | DRL | reference | gap [95 % CI] | relative |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        g = r["gap"]
        lines.append(
            f"| {r['run']} | {r['ssdp']} | {r['seed']} | {r['reference_controller']}"
            f"{' (trained predecessors)' if r['trained_predecessors'] else ''} | "
            f"{r['drl']['mean']:.4f} | {r['reference']['mean']:.4f} | {g['mean']:+.4f} "
            f"[{g['low']:+.4f}, {g['high']:+.4f}] | {100 * r['relative']:+.2f} % |"
        )
    return "\n".join(lines) + "\n"
