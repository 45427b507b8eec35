"""Fig 7: the value of V2X information (eq38) for vehicle 4, from Monte-Carlo test episodes.

Writes ``fig7_kl.csv`` (long format), ``fig7_kl.png`` (one panel per estimator)
and ``fig7_readings.md`` (which of the paper's readings the data support).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.analysis.cmi import EstimatorBiasWarning
from v2xplatoon.analysis.voi import DEFAULT_PM, VoIResult, record_samples, value_of_information
from v2xplatoon.experiments.plots import fig7_kl
from v2xplatoon.io import atomic_write_text, write_csv
from v2xplatoon.sim.leader import LeaderModel
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller

__all__ = ["run_value_of_information", "paper_readings"]

METHODS = ("gaussian", "knn", "histogram")


def paper_readings(res: VoIResult) -> dict[str, bool]:
    """Check the paper's Fig 7 readings on one estimator's curves.

    * ``P4 highest at every step`` (forced by the chain rule when the estimator is
      consistent: not evidence by itself);
    * ``others peak early and decay``: each non-P4 curve peaks in the first 10
      steps and ends below half its peak;
    * ``TPF below PLF`` on average over steps;
    * ``TPLF ~ TPF``: mean absolute difference below 0.02 nats or below the
      shuffled-data floor.
    """
    v = {pm: np.nan_to_num(a, posinf=1e6) for pm, a in res.values.items()}
    others = [pm for pm in v if pm != "P4"]
    out: dict[str, bool] = {}
    if "P4" in v:
        out["P4 highest at every step"] = bool(
            all(np.all(v["P4"] >= v[pm] - 1e-12) for pm in others)
        )
    decays = []
    for pm in others:
        a = v[pm]
        peak = int(np.argmax(a))
        decays.append(peak < 10 and a[-5:].mean() < 0.5 * a[peak] and a[peak] > 0)
    out["others peak early and decay"] = bool(decays) and all(decays)
    if "TPF" in v and "PLF" in v:
        out["TPF below PLF"] = bool(v["TPF"].mean() < v["PLF"].mean())
    if "TPF" in v and "TPLF" in v:
        floor = float(np.mean(np.abs(res.shuffled["TPF"])))
        out["TPLF ~ TPF"] = bool(np.mean(np.abs(v["TPLF"] - v["TPF"])) < max(0.02, floor))
    return out


def run_value_of_information(
    out_dir: str | Path,
    params: PlatoonParams,
    predecessors: Mapping[int, Controller],
    leader: LeaderModel,
    vehicle: int = 4,
    episodes: int = 200,
    seed: int = 0,
    methods: Sequence[str] = METHODS,
    pms: Sequence[str] = DEFAULT_PM,
    shuffles: int = 5,
    source: str = "",
) -> dict[str, Any]:
    """Record samples, estimate eq38 with every method, write CSV, PNG and readings."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    samples = record_samples(params, predecessors, vehicle, leader, episodes, seed)
    rows: list[dict[str, Any]] = []
    readings: dict[str, dict[str, bool]] = {}
    for method in methods:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EstimatorBiasWarning)
            res = value_of_information(samples, pms, "P5", method, shuffles, seed)
        rows += res.rows()
        readings[method] = paper_readings(res)
    csv_path = write_csv(
        out / "fig7_kl.csv", rows, ["method", "pm", "pn", "k", "value", "shuffled"]
    )
    fig7_kl(csv_path, out / "fig7_kl.png")
    names = sorted({k for r in readings.values() for k in r})
    lines = [
        "### Fig 7: which of the paper's readings do our data support?",
        "",
        f"Vehicle {vehicle}, {episodes} Monte-Carlo episodes (seed {seed}), predecessors: "
        f"{source or 'given controllers'}. eq38 = I(u_{{i-1,k+1}}; I_P5 minus I_Pm | I_Pm).",
        "",
        "| reading | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for name in names:
        cells = [
            ("yes" if readings[m].get(name) else "no") if name in readings[m] else "-"
            for m in methods
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The chain rule forces P4 >= Pm and TPF >= TPLF for the true values, so "
        "those orderings are not evidence by themselves. Compare every curve with its "
        "shuffled-data value (dotted in fig7_kl.png): where they meet, the estimate is "
        "estimator bias, not information.",
    ]
    atomic_write_text(out / "fig7_readings.md", "\n".join(lines) + "\n")
    return {"readings": readings, "rows": len(rows)}


def trained_predecessors(
    results: str | Path, seed: int | None = None, vehicle: int = 4
) -> tuple[PlatoonParams, dict[int, Controller], LeaderModel, str]:
    """Load the trained vehicles ``1..vehicle-1`` of a platoon reproduction folder.

    Raises ``ValueError`` naming what is missing or inconsistent.
    """
    from v2xplatoon.runs.folder import RUNS, RunFolder, run_dir, vehicle_run_name
    from v2xplatoon.runs.spec import policy_for_seed, read_spec

    root = Path(results)
    dirs = {j: run_dir(root, vehicle_run_name(j)) for j in range(1, vehicle)}
    missing = [j for j, d in dirs.items() if not RunFolder(d).config.exists()]
    if missing:
        raise ValueError(
            f"analyze: {root} lacks trained vehicles {missing} (expected "
            f"{RUNS}/{vehicle_run_name('<j>')} of a `reproduce platoon` results folder), or "
            "run them on clipped LQR(P4) instead (predecessors: lqr)"
        )
    specs = {j: read_spec(d) for j, d in dirs.items()}
    first = specs[1]
    for j, s in specs.items():
        if s.platoon_params() != first.platoon_params() or s.leader_std != first.leader_std:
            raise ValueError(
                f"analyze: vehicle {j}'s run has other platoon settings than "
                "vehicle 1's (params or leader_std differ)"
            )
    use_seed = first.seeds[0] if seed is None else seed
    ctrls = {j: policy_for_seed(dirs[j], use_seed, j) for j in specs}
    task = first.task("P4", use_seed)
    return first.platoon_params(), ctrls, task.leader, f"trained FH-DDPG (seed {use_seed})"
