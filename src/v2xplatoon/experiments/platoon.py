"""``v2xplatoon reproduce platoon``: paper Table 6 (Sec. VI-C) for vehicle 4.

Training protocol (docs/experiments.md §2): resumable runs, seed ``s`` of every vehicle
trained behind seed ``s`` of its predecessors:

- the chain: vehicles 1, 2, 3, 4, 5 under P4, each behind its trained predecessors;
- vehicle 4 under PF2, PLF, TPF and under TPLF, P5 behind trained vehicles 1-3 (vehicle 5,
  which these SSDPs never see, on clipped LQR), and under P6 (which observes vehicle 5)
  behind trained vehicles 1-3 and 5;
- independent of all of them, vehicle 4 under all seven SSDPs in the linear platoon.

Every run starts as soon as the runs it follows have finished (:meth:`Plan.jobs`).

Vehicle 4's members are evaluated on one common test set. References on the
same test set: clipped LQR(P4) for vehicle 4 behind the *trained* predecessors
(per seed, paired with the DRL runs), and the optima of a *linear* platoon
(predecessors on clipped LQR(P4)): exact LQR for P5/P6 and the optimal linear
feedback for P4 and the partial-information SSDPs (and the heuristic LQR(P4)).
Beside it, vehicle 4 trained in the linear platoon against those optima
(``linear.md``) and every P4 follower against clipped LQR(P4) behind the same
predecessors (``followers.md``). Files: ``table6.md``, ``table6.csv``, those
tables and the run folders under ``runs/``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from v2xplatoon.experiments.common import collect_returns, run_all
from v2xplatoon.experiments.optimum import (
    REFERENCE_FOR,
    VEHICLE4_SSDPS,
    gap_cell,
    linear_references,
    optimum_gap_rows,
    optimum_returns,
    write_gap_table,
)
from v2xplatoon.experiments.paper import PAPER_RANKING_TABLE6, TABLE6
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import build_table, markdown_table
from v2xplatoon.io import atomic_write_json, atomic_write_text, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import run_dir, vehicle_run_name
from v2xplatoon.runs.spec import TrainSpec, load_policies
from v2xplatoon.runs.train import train_job
from v2xplatoon.sim.ssdp import get_ssdp

__all__ = ["reproduce_platoon", "plan", "Plan", "write_platoon_results"]

FOLLOWERS = (1, 2, 3, 4, 5)
"""The followers trained under P4 in the chain."""

OTHER_GROUPS = (("PF2", "PLF", "TPF"), ("TPLF", "P5"), ("P6",))
"""Vehicle 4's other SSDPs, one ensemble (run folder) per group; only the last observes
vehicle 5. Two groups that need only vehicles 1-3 keep both cores busy while vehicles 4
and 5 train."""


class Plan(NamedTuple):
    """The training runs of the reproduction."""

    chain: list[Job]
    """Vehicles 1..5 under P4, each behind its trained predecessors (in this order)."""
    others: list[Job]
    """Vehicle 4 under the other SSDPs (:data:`OTHER_GROUPS`); the last one, P6, runs
    behind trained vehicle 5 too."""
    linear: Job
    """Vehicle 4 under every SSDP behind clipped-LQR(P4) followers (independent)."""

    def jobs(self) -> list[Job]:
        """Every run, each ``after`` the runs whose vehicles it trains behind.

        The order is the priority among ready runs, chosen from measured run times on a
        two-worker pool: vehicle 1, the long linear run beside the chain, the chain to
        vehicle 5, then TPLF-P5 while the linear run ends, PF2-PLF-TPF when it has, and P6
        last. Replayed on the run times of three timed reproductions
        (``benchmarks/replay_schedule.py``), this order ends within 2.2 % of a perfect
        split over two cores, and 2-4 % before the order that starts PF2-PLF-TPF right
        after vehicle 4.
        """
        pf2, tplf, p6 = self.others
        return [*self.chain[:1], self.linear, *self.chain[1:], tplf, pf2, p6]


def plan(out: Path, base: Mapping[str, Any]) -> Plan:
    """Every training run of a reproduction into ``out`` with the preset's ``base`` spec."""

    def job(vehicle: int, ssdps: list[str], others: dict[int, str], what: str = "P4") -> Job:
        name = vehicle_run_name(vehicle, what)
        after = tuple(vehicle_run_name(j) for j in sorted(others))
        spec = TrainSpec.from_dict(
            {
                **base,
                "scenario": "platoon",
                "vehicle": vehicle,
                "ssdps": ssdps,
                "others": {str(k): v for k, v in others.items()},
            }
        )
        return replace(train_job(name, spec, run_dir(out, name)), after=after)

    folder = {j: str(run_dir(out, vehicle_run_name(j))) for j in FOLLOWERS}
    chain = [job(j, ["P4"], {i: folder[i] for i in range(1, j)}) for j in FOLLOWERS]
    others = []
    for group in OTHER_GROUPS:
        seen = (1, 2, 3, 5) if any(_sees_followers(s) for s in group) else (1, 2, 3)
        others.append(job(4, list(group), {j: folder[j] for j in seen}, "-".join(group)))
    return Plan(chain, others, job(4, list(VEHICLE4_SSDPS), {}, what="linear"))


def _sees_followers(ssdp: str) -> bool:
    """Whether ``ssdp`` observes vehicles behind the observer (then vehicle 4's run needs the
    trained vehicle 5; otherwise nothing of vehicle 5 reaches it)."""
    return any(f.vehicles == "followers" for f in get_ssdp(ssdp).fields)


def reproduce_platoon(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run every training run (resuming finished ones), then write Table 6.

    The runs share the pool's cores, each starting when its predecessors are done
    (:meth:`Plan.jobs`). ``overrides``
    replace FHDDPGConfig fields of the preset (e.g. ``dtype``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset("platoon", preset_name, overrides)
    runs = plan(out, cfg["spec"])
    run_all(runs.jobs(), "platoon FH-DDPG", backend, workers, quiet)
    return write_platoon_results(out, runs, preset_name)


def _lqr_behind_trained(spec: TrainSpec) -> np.ndarray:
    """``(seeds, episodes)``: clipped LQR(P4) for the spec's vehicle behind seed ``s``'s
    trained predecessors (the followers' reference, paired with their DRL runs)."""
    from v2xplatoon.control.lqr import lqr_controller
    from v2xplatoon.sim.evaluation import evaluate_task

    rows = []
    for seed in spec.seeds:
        task = spec.task("P4", seed)
        ctrl = lqr_controller(task.params, task.vehicle, "P4")
        res = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed)
        rows.append(res.returns)
    return np.array(rows)


def _follower_rows(runs: Plan) -> list[dict[str, Any]]:
    """Every P4 follower of the chain against clipped LQR(P4) behind the same predecessors."""
    out = []
    for job in runs.chain:
        spec = TrainSpec.from_dict(job.spec)
        drl = collect_returns([Path(job.out_dir)])["P4"].mean(axis=1)
        ref = _lqr_behind_trained(spec).mean(axis=1)
        gaps = 100.0 * (ref - drl) / np.abs(ref)
        out.append(
            {
                "vehicle": spec.controlled,
                "drl_mean": float(drl.mean()),
                "lqr_mean": float(ref.mean()),
                "gap_mean_pct": float(gaps.mean()),
                "gap_min_pct": float(gaps.min()),
                "gap_max_pct": float(gaps.max()),
                "worst_ratio": float((drl / ref).max()),
            }
        )
    return out


def _followers_markdown(rows: list[dict[str, Any]]) -> str:
    head = ["vehicle", "FH-DDPG (P4)", "clipped LQR (P4)", "gap % (min..max)", "worst run / ref"]
    lines = [
        "# Followers under P4, each behind its trained predecessors",
        "",
        "Per seed, the trained follower and clipped LQR(P4) in its place behind the same trained "
        "predecessors, on the common test set; averages over seeds.",
        "",
    ]
    cells = [
        [
            str(r["vehicle"]),
            f"{r['drl_mean']:.4f}",
            f"{r['lqr_mean']:.4f}",
            gap_cell(r),
            f"{r['worst_ratio']:.3f}",
        ]
        for r in rows
    ]
    return "\n".join([*lines, *markdown_table(head, cells)]) + "\n"


def _write_linear(out: Path, job: Job, preset_name: str) -> None:
    """``linear.md``/``.csv``: the linear-platoon run against each SSDP's optimum."""
    spec = TrainSpec.from_dict(job.spec)
    drl = collect_returns([Path(job.out_dir)])
    ssdps = tuple(s for s in VEHICLE4_SSDPS if s in drl)
    rows = optimum_gap_rows(preset_name, {s: drl[s] for s in ssdps}, optimum_returns(spec, ssdps))
    note = (
        f"Preset `{preset_name}`; vehicle 4 trained behind clipped-LQR(P4) followers, "
        f"{len(spec.seeds)} seeds, {spec.eval_episodes} common test episodes (seed "
        f"{spec.eval_seed}). gap = distance of a seed's average below the SSDP's optimum "
        "(optimal-linear for P4..TPLF, lqr-full for P5/P6), mean over seeds (range in brackets)."
    )
    title = "Vehicle 4 of the linear platoon against each SSDP's optimum"
    write_gap_table(out, "linear", title, rows, {preset_name: f"FH-DDPG, `{preset_name}`"}, note)


def write_platoon_results(out: Path, runs: Plan, preset_name: str) -> dict[str, Any]:
    """Table 6 (md + csv), the followers' and the linear platoon's tables from finished runs."""
    v4_dirs = [Path(j.out_dir) for j in (runs.chain[3], *runs.others)]
    for job in [*runs.chain, *runs.others, runs.linear]:
        load_policies(Path(job.out_dir))  # clear error if a run is unfinished
    spec = TrainSpec.from_dict(runs.others[-1].spec)  # behind trained vehicles 1-3 and 5
    followers = _follower_rows(runs)
    atomic_write_text(out / "followers.md", _followers_markdown(followers))
    write_csv(out / "followers.csv", followers, list(followers[0]))
    _write_linear(out, runs.linear, preset_name)
    drl = collect_returns(v4_dirs)
    drl = {s: drl[s] for s in VEHICLE4_SSDPS if s in drl}
    trained_ref = _lqr_behind_trained(spec)
    refs: dict[str, np.ndarray] = {"LQR (P4), trained predecessors": trained_ref.mean(axis=0)}
    refs.update(linear_references(spec))
    refs.update(linear_references(spec, ("P4",), {"P4": "lqr"}))  # the heuristic, for scale
    lin_p4 = "optimal-linear (P4), linear platoon"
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
