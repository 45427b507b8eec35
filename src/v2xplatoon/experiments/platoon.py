"""``v2xplatoon reproduce platoon``: paper Table 6 (Sec. VI-C) for vehicle 4.

Training protocol (docs/experiments.md §2), each stage one resumable job, seed ``s`` of every
vehicle trained beside seed ``s`` of its predecessors:

1. vehicles 1, 2, 3 under P4, in order, each with its trained predecessors;
2. vehicle 4 under P4, then vehicle 5 under P4 (P6 observes it);
3. vehicle 4 under PF2, PLF, TPF, TPLF, P5 and P6 as one ensemble.

Vehicle 4's members are evaluated on one common test set. References on the
same test set: clipped LQR(P4) for vehicle 4 behind the *trained* predecessors
(per seed, paired with the DRL runs), and the optimal-control references of a
*linear* platoon (predecessors on clipped LQR(P4)): LQR(P4), exact LQR for
P5/P6 and the optimal linear feedback for the partial-information SSDPs, when
those controllers are registered. Files: ``table6.md``, ``table6.csv`` and the
run folders under ``runs/``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments.common import collect_returns, run_stages
from v2xplatoon.experiments.paper import PAPER_RANKING_TABLE6, TABLE6
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import build_table
from v2xplatoon.io import atomic_write_json, atomic_write_text, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import run_dir, vehicle_run_name
from v2xplatoon.runs.spec import TrainSpec, load_policies
from v2xplatoon.runs.train import train_job

__all__ = ["reproduce_platoon", "stages", "VEHICLE4_SSDPS", "linear_references"]

VEHICLE4_SSDPS = ("P4", "PF2", "PLF", "TPF", "TPLF", "P5", "P6")

REFERENCE_FOR = {"P4": "lqr", "P5": "lqr-full", "P6": "lqr-full"}
"""Optimal-control reference controller per SSDP in the linear platoon; others:
``optimal-linear`` (optimal linear time-varying feedback)."""


def stages(out: Path, base: dict[str, Any], others_ssdps: list[str]) -> list[list[Job]]:
    """The training stages as lists of jobs (jobs of one stage are independent)."""

    def job(vehicle: int, ssdps: list[str], others: dict[int, str], what: str = "P4") -> Job:
        name = vehicle_run_name(vehicle, what)
        spec = TrainSpec.from_dict(
            {
                **base,
                "scenario": "platoon",
                "vehicle": vehicle,
                "ssdps": ssdps,
                "others": {str(k): v for k, v in others.items()},
            }
        )
        return train_job(name, spec, run_dir(out, name))

    folder = {j: str(run_dir(out, vehicle_run_name(j))) for j in (1, 2, 3, 4, 5)}
    return [
        [job(1, ["P4"], {})],
        [job(2, ["P4"], {1: folder[1]})],
        [job(3, ["P4"], {1: folder[1], 2: folder[2]})],
        [job(4, ["P4"], {j: folder[j] for j in (1, 2, 3)})],
        [job(5, ["P4"], {j: folder[j] for j in (1, 2, 3, 4)})],
        [job(4, others_ssdps, {j: folder[j] for j in (1, 2, 3, 5)}, what="others")],
    ]


def reproduce_platoon(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run every stage (resuming finished ones), then write Table 6.

    ``overrides`` replace FHDDPGConfig fields of the preset (e.g. ``dtype``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset("platoon", preset_name, overrides)
    plan = stages(out, cfg["spec"], [s for s in VEHICLE4_SSDPS if s != "P4"])
    all_jobs = [j for st in plan for j in st]
    run_stages(plan, "platoon FH-DDPG", backend, workers, quiet)
    v4_dirs = [Path(all_jobs[3].out_dir), Path(all_jobs[5].out_dir)]
    return write_platoon_results(out, v4_dirs, TrainSpec.from_dict(all_jobs[5].spec), preset_name)


def _trained_predecessor_references(spec: TrainSpec) -> np.ndarray:
    """``(seeds, episodes)``: clipped LQR(P4) for vehicle 4 behind seed ``s``'s trained cars."""
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.sim.evaluation import evaluate_task

    rows = []
    for seed in spec.seeds:
        task = spec.task("P4", seed)
        ctrl = lqr_controller(task.params, task.vehicle, "P4")
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        rows.append(res.returns)
    return np.array(rows)


def linear_references(
    spec: TrainSpec, ssdps: tuple[str, ...] = VEHICLE4_SSDPS
) -> dict[str, np.ndarray]:
    """Per-episode returns of the optimal-control references in the linear platoon.

    Every other follower runs clipped LQR(P4); vehicle 4 runs ``REFERENCE_FOR``
    its SSDP (``optimal-linear`` otherwise). Controllers that are not registered
    are skipped.
    """
    from v2xplatoon.control.registry import CONTROLLERS, make_task_controller
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task

    p = spec.platoon_params()
    out = {}
    for ssdp in ssdps:
        name = REFERENCE_FOR.get(ssdp, "optimal-linear")
        if name not in CONTROLLERS:
            continue
        task = make_task(
            "platoon", ssdp=ssdp, vehicle=spec.controlled, params=p, leader_std=spec.leader_std
        )
        ctrl = make_task_controller(name, task, spec.leader_std)
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        out[f"{name} ({ssdp}), linear platoon"] = res.returns
    return out


def write_platoon_results(
    out: Path, v4_dirs: list[Path], spec: TrainSpec, preset_name: str
) -> dict[str, Any]:
    """Table 6 (md + csv) from vehicle 4's finished run folders."""

    for d in v4_dirs:
        load_policies(d)  # clear error if a run is unfinished
    drl = collect_returns(v4_dirs)
    drl = {s: drl[s] for s in VEHICLE4_SSDPS if s in drl}
    trained_ref = _trained_predecessor_references(spec)
    refs: dict[str, np.ndarray] = {"LQR (P4), trained predecessors": trained_ref.mean(axis=0)}
    linear = linear_references(spec)
    refs.update(linear)
    lin_p4 = "lqr (P4), linear platoon"
    pairs = []
    for s in drl:
        if s == "P4":
            continue
        ref_name = f"{REFERENCE_FOR.get(s, 'optimal-linear')} ({s}), linear platoon"
        pairs.append((s, "P4", ref_name, lin_p4))
    notes = [
        f"Preset `{preset_name}`; vehicle 4 of the paper's platoon; {spec.eval_episodes} common "
        f"test episodes (seed {spec.eval_seed}). gap = distance below clipped LQR(P4) behind "
        "the same trained predecessors (averaged over seeds).",
        "Reference rows marked *linear platoon* put every other follower on clipped LQR(P4): "
        "there the optimum is known, so the reference differences are the value of the "
        "information itself; DRL differences beyond them are learning effects.",
        "The paper also reports P5 > P6 (Lemma 3: equal at the optimum).",
    ]
    table = build_table(
        "Table 6: platoon, vehicle 4 (FH-DDPG)",
        drl,
        refs,
        TABLE6,
        pairs,
        gap_reference="LQR (P4), trained predecessors",
        notes=notes,
    )
    atomic_write_text(out / "table6.md", table.markdown(PAPER_RANKING_TABLE6))
    write_csv(out / "table6.csv", table.rows(), table.columns)
    atomic_write_json(
        out / "table6_ranking.json", {"ours": table.ranking(), "paper": list(PAPER_RANKING_TABLE6)}
    )
    return {"ranking": table.ranking()}
