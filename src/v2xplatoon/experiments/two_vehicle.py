"""``v2xplatoon reproduce two-vehicle``: paper Table 3 and Figs 4-6 (Sec. VI-B).

P1, P2, P3 x 5 seeds are trained as FH-DDPG ensembles (one job per group of
the preset), evaluated on one common test set, and compared with the
clipped-LQR references on the same episodes. Files written into ``--out``:
``table3.md``, ``table3.csv``, ``fig4_convergence.png``, ``fig5_q_scatter.png``,
``fig6_trajectory.png`` and, per job, a resumable run folder under ``runs/``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments.common import collect_returns, concat_csv, run_stages
from v2xplatoon.experiments.paper import TABLE3
from v2xplatoon.experiments.plots import (
    fig4_convergence,
    fig5_q_scatter,
    fig6_trajectory,
)
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import build_table
from v2xplatoon.io import atomic_write_text, read_rows, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.train import TrainSpec

__all__ = ["reproduce_two_vehicle", "reference_returns", "write_two_vehicle_results"]

SSDPS = ("P1", "P2", "P3")


def reference_returns(spec: TrainSpec, ssdps: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per-episode returns of the clipped-LQR references on the run's common test set.

    ``LQR (P3)`` and ``LQR (P2)`` are optimal before clipping; ``LQR gains on P1``
    applies P3's gains to P1's state (the predecessor terms dropped).
    """
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.sim.evaluation import evaluate_task

    out = {}
    for ssdp in ssdps:
        task = spec.task(ssdp, spec.seeds[0])
        ctrl = lqr_controller(task.params, task.vehicle, ssdp)
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        label = f"LQR gains on {ssdp}" if ssdp == "P1" else f"LQR ({ssdp})"
        out[label] = res.returns
    return out


def _jobs(out: Path, base: Mapping[str, Any], groups: list[dict[str, Any]]) -> list[Job]:
    jobs = []
    for g in groups:
        spec = TrainSpec.from_dict({**base, **g})
        name = "-".join(spec.ssdps) + "_seeds" + "-".join(map(str, spec.seeds))
        jobs.append(
            Job(
                name,
                "v2xplatoon.runs.train:train_run",
                spec.to_dict(),
                str(out / "runs" / name),
            )
        )
    return jobs


def reproduce_two_vehicle(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Train, evaluate and write Table 3 and Figs 4-6 into ``out_dir``.

    ``overrides`` replace FHDDPGConfig fields of the preset (e.g. ``dtype``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset("two-vehicle", preset_name, overrides)
    jobs = _jobs(out, cfg["spec"], cfg["groups"])
    specs = [TrainSpec.from_dict(j.spec) for j in jobs]
    baseline: list[Job] = []
    if "ddpg" in cfg:  # the standard-DDPG baseline rows
        train = TrainSpec.from_dict(
            {**cfg["spec"], "ssdps": cfg["ddpg"]["ssdps"], "seeds": cfg["ddpg"]["seeds"]}
        )
        baseline = [
            Job(
                "ddpg",
                "v2xplatoon.runs.train:train_ddpg_run",
                {"train": train.to_dict(), "ddpg": cfg["ddpg"]["config"]},
                str(out / "runs" / "ddpg"),
            )
        ]
    run_stages([jobs + baseline], "two-vehicle FH-DDPG", backend, workers, quiet)
    return write_two_vehicle_results(
        out,
        [Path(j.out_dir) for j in jobs],
        specs[0],
        preset_name,
        [Path(j.out_dir) for j in baseline],
    )


def write_two_vehicle_results(
    out: Path,
    run_dirs: list[Path],
    spec: TrainSpec,
    preset_name: str,
    baseline_dirs: list[Path] | None = None,
) -> dict[str, Any]:
    """Table 3 (md + csv) and Figs 4-6 from finished run folders."""
    drl = collect_returns(run_dirs)
    drl = {s: drl[s] for s in SSDPS if s in drl}
    drl.update(collect_returns(baseline_dirs or []))
    refs = reference_returns(spec, tuple(s for s in drl if s in SSDPS))
    notes = [
        f"Preset `{preset_name}`; {spec.eval_episodes} common test episodes (seed "
        f"{spec.eval_seed}), leader input N(0, {spec.leader_std}^2) clipped. gap = relative "
        "distance of the average below clipped LQR (P3).",
        "The reference differences show the value of the information at the optimum; DRL "
        "differences beyond them are learning effects (the CI across runs carries the seed "
        "spread).",
    ]
    table = build_table(
        "Table 3: two-vehicle performance (FH-DDPG)",
        drl,
        refs,
        TABLE3,
        pairs=[("P3", "P2", "LQR (P3)", "LQR (P2)"), ("P2", "P1", "LQR (P2)", "LQR gains on P1")],
        gap_reference="LQR (P3)",
        notes=notes,
    )
    atomic_write_text(out / "table3.md", table.markdown(("P3", "P2", "P1")))
    rows = [{**r, "name": "LQR" if r["name"] == "LQR (P3)" else r["name"]} for r in table.rows()]
    write_csv(out / "table3.csv", rows, table.columns)
    fig4_convergence(
        concat_csv(run_dirs, "convergence.csv", out / "fig4_convergence.csv"),
        out / "fig4_convergence.png",
    )
    fig5_q_scatter(
        concat_csv(run_dirs, "q_scatter.csv", out / "fig5_q_scatter.csv"),
        out / "fig5_q_scatter.png",
    )
    traj = concat_csv(run_dirs, "trajectory.csv", out / "fig6_trajectory_all.csv")
    first = [r for r in read_rows(traj) if r["run"] == "1"]
    fig6_trajectory(
        write_csv(out / "fig6_trajectory.csv", first, list(first[0])), out / "fig6_trajectory.png"
    )
    return {"table": rows, "out": str(out)}
