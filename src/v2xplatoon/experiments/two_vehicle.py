"""``v2xplatoon reproduce two-vehicle``: paper Table 3 and Figs 4-6 (Sec. VI-B).

P1, P2, P3 x 5 seeds are trained as FH-DDPG ensembles (one job per group of
the preset), evaluated on one common test set, and compared with the
clipped-LQR references on the same episodes (docs/experiments.md §1). Files
written into ``--out``: ``table3.md``, ``table3.csv``, ``fig4_convergence.*``
(the runs' convergence data), ``fig4_step_curves.*`` (the learning curves of the preset's
``curve_steps``), ``fig5_q_scatter.*`` and ``fig6_trajectory.*``
(extracted here from the finished runs' policies) and, per job, a resumable
run folder under ``runs/``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments.common import collect_returns, concat_csv, run_all
from v2xplatoon.experiments.paper import TABLE3
from v2xplatoon.experiments.plots import (
    fig4_convergence,
    fig4_step_curves,
    fig5_q_scatter,
    fig6_trajectory,
)
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import build_table
from v2xplatoon.io import atomic_write_text, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import DDPG_RUN, RunFolder, ensemble_run_name, run_dir
from v2xplatoon.runs.spec import TrainSpec, read_spec
from v2xplatoon.runs.train import ddpg_job, train_job
from v2xplatoon.sim.evaluation import evaluate_task

__all__ = [
    "reproduce_two_vehicle",
    "two_vehicle_jobs",
    "reference_returns",
    "member_figure_rows",
    "write_two_vehicle_results",
]

SSDPS = ("P1", "P2", "P3")


def reference_returns(spec: TrainSpec, ssdps: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per-episode returns of the clipped-LQR references on the run's common test set.

    ``LQR (P3)`` and ``LQR (P2)`` are optimal before clipping; ``LQR gains on P1``
    applies P3's gains to P1's state (the predecessor terms dropped).
    """
    from v2xplatoon.control.lqr import lqr_controller

    out = {}
    for ssdp in ssdps:
        task = spec.task(ssdp, spec.seeds[0])
        ctrl = lqr_controller(task.params, task.vehicle, ssdp)
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        label = f"LQR gains on {ssdp}" if ssdp == "P1" else f"LQR ({ssdp})"
        out[label] = res.returns
    return out


def two_vehicle_jobs(out: Path, cfg: Mapping[str, Any]) -> tuple[list[Job], list[Job]]:
    """The FH-DDPG ensembles of preset ``cfg`` (:func:`.presets.preset`) and its DDPG
    baseline (empty without one), each writing into its folder of ``out``."""
    jobs = []
    for g in cfg["groups"]:
        spec = TrainSpec.from_dict({**cfg["spec"], **g})
        name = ensemble_run_name(spec.ssdps, spec.seeds)
        jobs.append(train_job(name, spec, run_dir(out, name)))
    baseline: list[Job] = []
    if "ddpg" in cfg:  # the standard-DDPG baseline rows
        d = cfg["ddpg"]
        train = TrainSpec.from_dict({**cfg["spec"], "ssdps": d["ssdps"], "seeds": d["seeds"]})
        baseline = [ddpg_job(DDPG_RUN, train, d["config"], run_dir(out, DDPG_RUN))]
    return jobs, baseline


FIG5_EPISODES = 10
"""Test episodes per member in the Fig 5 scatter."""
FIG5_COLUMNS = ["ssdp", "run", "episode", "k", "q", "return_to_go"]
FIG6_COLUMNS = ["ssdp", "run", "seed", "k", "e_p", "e_v", "acc", "u"]


def member_figure_rows(
    spec: TrainSpec, ssdp: str, seed: int, policy: Any
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig 5 and Fig 6 rows of member ``(ssdp, seed)`` on the run's common test set.

    Fig 5: the critic's ``Q_k(s_k, a_k)`` against the observed scaled return-to-go
    from step ``k`` on the first :data:`FIG5_EPISODES` test episodes. Fig 6: the
    first test episode's ``e_p, e_v, acc, u`` per step.
    """
    task = spec.task(ssdp, seed)
    res = evaluate_task(task, policy, spec.eval_episodes, spec.eval_seed)
    tr, i, run = res.trajectory, spec.controlled, spec.run_index(seed)
    rewards = tr.rewards[:, :, i]  # (K, B)
    to_go = np.cumsum(rewards[::-1], axis=0)[::-1]
    n_q = min(FIG5_EPISODES, rewards.shape[1])
    q_rows: list[dict[str, Any]] = []
    traj_rows: list[dict[str, Any]] = []
    for k in range(task.params.horizon):
        obs = policy.ssdp.observe(tr.state_at(k), tr.inputs[k], i)[:n_q]
        q = policy.critic_value(k, obs, tr.inputs[k, :n_q, i])
        q_rows += [
            {
                "ssdp": ssdp,
                "run": run,
                "episode": b,
                "k": k,
                "q": float(q[b]),
                "return_to_go": float(to_go[k, b]),
            }
            for b in range(n_q)
        ]
        traj_rows.append(
            {
                "ssdp": ssdp,
                "run": run,
                "seed": seed,
                "k": k,
                "e_p": float(tr.spacing_error[k, 0, i]),
                "e_v": float(tr.speed_error[k, 0, i]),
                "acc": float(tr.acc[k, 0, i]),
                "u": float(tr.inputs[k, 0, i]),
            }
        )
    return q_rows, traj_rows


def _figure_rows(run_dirs: list[Path]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Fig 5 and Fig 6 rows of every member of the finished runs, in run and member order."""
    q_rows: list[dict[str, Any]] = []
    traj_rows: list[dict[str, Any]] = []
    for d in run_dirs:
        spec, folder = read_spec(d), RunFolder(d)
        for ssdp, seed in spec.members:
            q, traj = member_figure_rows(
                spec, ssdp, seed, folder.load_policy(ssdp, seed, spec.member_ssdp(ssdp))
            )
            q_rows += q
            traj_rows += traj
    return q_rows, traj_rows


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
    jobs, baseline = two_vehicle_jobs(out, cfg)
    specs = [TrainSpec.from_dict(j.spec) for j in jobs]
    run_all(jobs + baseline, "two-vehicle FH-DDPG", backend, workers, quiet)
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
        concat_csv([RunFolder(d).convergence for d in run_dirs], out / "fig4_convergence.csv"),
        out / "fig4_convergence.png",
    )
    curves = [RunFolder(d).step_curves for d in run_dirs if RunFolder(d).step_curves.exists()]
    if curves:
        fig4_step_curves(
            concat_csv(curves, out / "fig4_step_curves.csv"), out / "fig4_step_curves.png"
        )
    q_rows, traj_rows = _figure_rows(run_dirs)
    fig5_q_scatter(
        write_csv(out / "fig5_q_scatter.csv", q_rows, FIG5_COLUMNS), out / "fig5_q_scatter.png"
    )
    write_csv(out / "fig6_trajectory_all.csv", traj_rows, FIG6_COLUMNS)
    first = [r for r in traj_rows if r["run"] == 1]
    fig6_trajectory(
        write_csv(out / "fig6_trajectory.csv", first, FIG6_COLUMNS), out / "fig6_trajectory.png"
    )
    return {"table": rows, "out": str(out)}
