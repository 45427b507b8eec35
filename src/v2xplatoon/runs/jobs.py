"""Job functions for :mod:`v2xplatoon.runs.backends`: pure functions of a JSON spec.

Each writes its results into ``out_dir`` and returns a JSON-able summary.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from v2xplatoon.io import write_csv
from v2xplatoon.runs.folder import REFERENCE_RETURNS, RunFolder

__all__ = ["evaluate_reference"]


def evaluate_reference(spec: dict[str, Any], out_dir: str) -> dict[str, Any]:
    """Evaluate a reference controller; writes ``eval.json`` and ``returns.csv`` into ``out_dir``.

    ``spec`` keys: ``controller``, ``scenario``, ``ssdp``, ``vehicle``, ``episodes``,
    ``seed``, ``leader_std`` (as ``v2xplatoon evaluate``).
    """
    from v2xplatoon.control.registry import make_task_controller
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    if spec.get("fail"):
        raise ValueError(f"job asked to fail: {spec['fail']}")
    task = make_task(
        spec.get("scenario", "two-vehicle"),
        ssdp=spec.get("ssdp"),
        vehicle=spec.get("vehicle"),
        leader_std=spec.get("leader_std", 1.0),
    )
    ctrl = make_task_controller(spec.get("controller", "lqr"), task, spec.get("leader_std", 1.0))
    res = evaluate_task(task, ctrl, spec.get("episodes", 200), spec.get("seed", 0))
    summary = {**res.summary(), "controller": spec.get("controller", "lqr"), "ssdp": task.ssdp.name}
    folder = RunFolder(out_dir)
    folder.write_eval_summary(summary)
    write_csv(
        folder.root / REFERENCE_RETURNS,
        ({"episode": i, "return": repr(float(r))} for i, r in enumerate(res.returns)),
        ["episode", "return"],
    )
    summary["returns_mean_check"] = float(np.mean(res.returns))
    return summary
