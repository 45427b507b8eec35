"""``reproduce leader-memory-trained``: Table 6 behind *trained* predecessors under each leader.

For every ``rho`` of ``settings["platoon_trained"]`` the chain of ``reproduce platoon``
(:func:`~v2xplatoon.experiments.platoon.plan`) is trained behind the leader
``gauss-markov:rho=R,std=1``: vehicles 1 to 4 under P4, each behind its trained
predecessors (seed ``s`` behind seed ``s``), and vehicle 4 under PF2, PLF, TPF and under
TPLF, P5 behind trained vehicles 1-3 (vehicle 5, which these SSDPs never see, on clipped
LQR). That is the paper's Table 6 protocol without vehicle 5's run, P6 (which observes
vehicle 5) and the linear platoon. The learner is the platoon preset with the experiment's
``platoon_fhddpg`` fields on top.

The reference of each SSDP and seed is its best linear feedback on the clipped problem,
fitted behind *that seed's* trained predecessors on validation-seed episodes
(:func:`~v2xplatoon.control.clipped_fit.fitted_linear_controller`, which simulates the
predecessors once, trained ones included). Both are scored on the runs' test episodes.
Gains over P4: FH-DDPG's paired by training seed, the best linear feedback's paired by
seed and test episode (95 % t-intervals). Files: ``platoon_trained.csv``,
``leader_memory_trained.md`` (:func:`trained_markdown`), ``timings.json``; the runs under
``runs/``. The presets are ``reproduce leader-memory``'s
(:data:`~v2xplatoon.experiments.leader_memory.PRESETS`), whose runs it does not need: it is
an experiment of its own because its chains alone train as long as all of those.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments import leader_memory as lm
from v2xplatoon.experiments import platoon
from v2xplatoon.experiments.common import collect_returns, one_torch_thread, run_all
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import markdown_table
from v2xplatoon.io import atomic_write_json, atomic_write_text, row_columns, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.spec import TrainSpec, load_policies
from v2xplatoon.stats import mean_interval, paired_difference

__all__ = [
    "reproduce_leader_memory_trained",
    "trained_plan",
    "trained_rows",
    "trained_markdown",
]


def reproduce_leader_memory_trained(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
) -> list[dict[str, Any]]:
    """Train every chain (resuming finished runs), fit the references, write the files;
    returns the rows of ``platoon_trained.csv``."""
    settings = lm.preset_settings(preset_name)
    if not settings.get("platoon_trained"):
        raise ValueError(f"preset: {preset_name!r} names no platoon_trained leaders")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = trained_plan(out, settings)
    t0 = time.perf_counter()
    run_all([j for js in jobs.values() for j in js], "chains FH-DDPG", backend, workers, quiet)
    timings = {"training_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    with one_torch_thread():
        rows = trained_rows(jobs, int(settings["fit_episodes"]))
    timings["references_s"] = time.perf_counter() - t0
    write_csv(out / "platoon_trained.csv", rows, row_columns(rows))
    atomic_write_json(out / "timings.json", timings)
    atomic_write_text(out / "leader_memory_trained.md", trained_markdown(rows))
    return rows


def trained_plan(out: Path, settings: Mapping[str, Any]) -> dict[float, list[Job]]:
    """``rho -> its jobs``: the chain's vehicles 1-4 under P4, then vehicle 4's two other
    groups (each job ``after`` the runs it trains behind; empty without
    ``settings["platoon_trained"]``, the list of ``rhos``)."""
    jobs: dict[float, list[Job]] = {}
    for rho in settings.get("platoon_trained") or []:
        base = preset("platoon", settings["learner"], settings.get("platoon_fhddpg"))["spec"]
        runs = platoon.plan(out / "runs" / f"trained_rho{rho:g}", {**base, **_leader(rho)})
        prefix = f"trained_rho{rho:g}_"
        chosen = [*runs.chain[:4], *runs.others[:2]]  # P6's group needs vehicle 5's run
        jobs[float(rho)] = [
            replace(j, name=prefix + j.name, after=tuple(prefix + a for a in j.after))
            for j in chosen
        ]
    return jobs


def _leader(rho: float) -> dict[str, Any]:
    return {"leader": lm.leader_spec_of(rho)}


def trained_rows(jobs: Mapping[float, Sequence[Job]], fit_episodes: int) -> list[dict[str, Any]]:
    """One row per ``rho`` and vehicle-4 SSDP of the finished runs ``jobs``
    (:func:`trained_plan`): the best linear feedback (averaged over the seeds' predecessors),
    FH-DDPG, the gap and both gains over P4."""
    rows: list[dict[str, Any]] = []
    for rho, js in jobs.items():
        mine = [j for j in js if TrainSpec.from_dict(j.spec).controlled == 4]
        for job in mine:
            load_policies(Path(job.out_dir))  # a clear error if a run is unfinished
        learned = collect_returns([Path(j.out_dir) for j in mine])  # ssdp -> (seeds, eps)
        spec = TrainSpec.from_dict(mine[-1].spec)  # behind trained vehicles 1-3
        ref = {s: _best_linear_per_seed(spec, s, fit_episodes) for s in learned}
        base = lm.PLATOON_BASELINE
        for ssdp, runs in learned.items():
            means = runs.mean(axis=1)
            row = {"rho": rho, **lm.compared_cells(ssdp, float(ref[ssdp].mean()), means)}
            if ssdp != base and base in learned:
                opt = paired_difference(ref[ssdp].ravel(), ref[base].ravel())
                got = mean_interval(means - learned[base].mean(axis=1))
                row.update(lm.gain_cells(opt, got))
                row["resolved"] = int(got.low > 0 or got.high < 0)
            rows.append(row)
    return rows


def _best_linear_per_seed(spec: TrainSpec, ssdp: str, fit_episodes: int) -> np.ndarray:
    """``(seeds, episodes)`` test returns of ``ssdp``'s best linear feedback for vehicle 4,
    fitted and scored behind each seed's trained predecessors."""
    rows = []
    for seed in spec.seeds:
        task = spec.task(ssdp, seed)
        args = (fit_episodes, spec.eval_episodes, spec.eval_seed)
        rows.append(lm.best_linear_returns(task, task.leader, *args))
    return np.array(rows)


def trained_markdown(rows: list[dict[str, Any]]) -> str:
    """``leader_memory_trained.md``: the table of ``rows`` with its reading."""
    head, cells = lm.gain_table(rows, "gain over P4", "+.5f", mark=True)
    return "\n".join(
        [
            "# The platoon behind trained predecessors (Table 6 under each leader)",
            "",
            "Vehicles 1-4 trained under P4 in a chain, each behind its trained predecessors "
            "(seed s behind seed s), and vehicle 4 under the other SSDPs behind trained "
            "vehicles 1-3, all under the same Gauss-Markov leader. Best linear = each SSDP's "
            "best linear feedback on the clipped problem, fitted behind each seed's trained "
            "predecessors on validation-seed episodes, averaged over the seeds. Gains over "
            "P4: best linear paired by seed and test episode, FH-DDPG paired by training "
            "seed (95 % t-intervals).",
            "",
            *markdown_table(head, cells),
            "",
        ]
    )
