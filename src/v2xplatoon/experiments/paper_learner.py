"""``v2xplatoon reproduce paper-learner``: Table 6's deciding contrast with the paper's learner.

The ``paper`` FH-DDPG settings (Table 2: 400-300-100 relu networks, learning rates
1e-5 / 1e-4, batch 128, replay 20000, OU noise, start states swept from the box, no
weight transfer, no target normalisation) train vehicle 4 under P4 and P5:

- behind clipped-LQR(P4) predecessors (the *linear* platoon, where each SSDP's optimum
  is exact), and
- behind predecessors that the same learner trained: vehicles 1, 2, 3 under P4, each
  behind its trained predecessors, as in the paper (vehicle 5, which P4 and P5 never
  see, on clipped LQR).

Seeds come in groups (:data:`SEED_GROUPS`), one ensemble per group and stage, so more
seeds can be added later without retraining the finished ones. Every run resumes after
its last finished step. Evaluated on the test episodes (:data:`~v2xplatoon.seeds.TEST_SEED`):
nothing is chosen here. Files: ``table.csv``, ``table.md`` (with the paired P5 - P4
across seeds), ``fig4_convergence.csv``/``.png`` (Fig 4: vehicle 4's test performance
while its step 0 trains) and the run folders under ``runs/``. The files are written as
soon as one kind of predecessors has finished (the linear contrast first) and rewritten
when the other does; ``table.md`` names the runs still training and their progress.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

from v2xplatoon.experiments.common import collect_returns, run_all, steps_total
from v2xplatoon.experiments.optimum import optimum_returns
from v2xplatoon.experiments.paper import TABLE6
from v2xplatoon.experiments.plots import fig4_convergence
from v2xplatoon.experiments.tables import markdown_table
from v2xplatoon.io import atomic_write_text, read_rows, write_csv
from v2xplatoon.runs.backends import Job, JobOutcome, cached_summary
from v2xplatoon.runs.folder import RunFolder, run_dir, vehicle_run_name
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import train_job
from v2xplatoon.seeds import TEST_SEED
from v2xplatoon.stats import mean_interval

__all__ = [
    "PRESETS",
    "SEED_GROUPS",
    "PaperPlan",
    "plan",
    "reproduce_paper_learner",
    "write_results",
]

SSDPS = ("P4", "P5")
"""Vehicle 4's SSDPs: the paper's deciding contrast (Table 6: P5 +0.0139 over P4)."""

PREDECESSORS = ("P1", "P2", "P3")
"""Vehicles 1-3, trained under P4 in the chain (the names are only their indices)."""

SEED_GROUPS: tuple[tuple[int, ...], ...] = ((0, 1, 2, 3, 4),)
"""Training seeds, one ensemble per group and stage; a new group adds seeds."""

PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "params": {"horizon": 6},
        "eval_episodes": 10,
        "convergence_episodes": 3,
        "fhddpg": {
            "episodes_per_step": 12,
            "actor_hidden": [16, 16],
            "critic_hidden": [16, 16],
            "batch_size": 8,
            "eval_every": 6,
        },
        "seed_groups": [[0, 1], [2]],
    },
    "paper": {
        # Table 2 with E = 1000: the TVT paper does not state E; the companion paper's 5000
        # would take about 25 h for this experiment on 2 cores (docs/paper-learner.md)
        "fhddpg": {"episodes_per_step": 1000},
    },
}
"""The experiment's presets: every FH-DDPG field not named keeps its Table 2 value."""


class PaperPlan(NamedTuple):
    """The training runs of the experiment, per seed group."""

    linear: list[Job]
    """Vehicle 4 under P4 and P5 behind clipped-LQR(P4) predecessors."""
    chain: list[list[Job]]
    """Per seed group, vehicles 1, 2, 3 under P4, each behind its trained predecessors."""
    trained: list[Job]
    """Vehicle 4 under P4 and P5 behind trained vehicles 1-3."""

    def jobs(self) -> list[Job]:
        """Every run in priority order: the linear contrast first (it needs nothing), then
        each group's chain and its vehicle 4."""
        out = list(self.linear)
        for chain, v4 in zip(self.chain, self.trained, strict=True):
            out += [*chain, v4]
        return out


def _group_tag(seeds: Sequence[int]) -> str:
    return f"s{seeds[0]}" if len(seeds) == 1 else f"s{seeds[0]}-{seeds[-1]}"


def plan(
    out: Path, base: Mapping[str, Any], seed_groups: Sequence[Sequence[int]] = SEED_GROUPS
) -> PaperPlan:
    """Every run into ``out`` for ``base`` (TrainSpec fields without scenario, vehicle,
    SSDPs, seeds and others)."""

    def job(vehicle: int, ssdps: Sequence[str], seeds: Sequence[int], what: str, others: dict):
        name = vehicle_run_name(vehicle, f"{what}_{_group_tag(seeds)}")
        spec = TrainSpec.from_dict(
            {
                **base,
                "scenario": "platoon",
                "vehicle": vehicle,
                "ssdps": list(ssdps),
                "seeds": list(seeds),
                "eval_seed": TEST_SEED,
                "others": {str(k): str(v) for k, v in others.items()},
            }
        )
        after = tuple(Path(v).name for v in others.values())
        return replace(train_job(name, spec, run_dir(out, name)), after=after)

    ssdps = "-".join(SSDPS)
    linear, chains, trained = [], [], []
    for seeds in seed_groups:
        linear.append(job(4, SSDPS, seeds, f"{ssdps}_lqr", {}))
        chain: list[Job] = []
        for j in range(1, len(PREDECESSORS) + 1):
            chain.append(
                job(j, ["P4"], seeds, "P4", {i + 1: c.out_dir for i, c in enumerate(chain)})
            )
        chains.append(chain)
        others = {i + 1: c.out_dir for i, c in enumerate(chain)}
        trained.append(job(4, SSDPS, seeds, f"{ssdps}_trained", others))
    return PaperPlan(linear, chains, trained)


def _preset(name: str, overrides: Mapping[str, Any] | None) -> tuple[dict, list[list[int]]]:
    if name not in PRESETS:
        raise ValueError(f"preset: unknown preset {name!r}; available: {sorted(PRESETS)}")
    base = {k: v for k, v in PRESETS[name].items() if k != "seed_groups"}
    base["fhddpg"] = {**base.get("fhddpg", {}), **(overrides or {})}
    groups = PRESETS[name].get("seed_groups", [list(g) for g in SEED_GROUPS])
    return base, [list(g) for g in groups]


def reproduce_paper_learner(
    out_dir: str | Path,
    preset_name: str = "paper",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Train every run (resuming finished ones), then write ``table.csv`` and ``table.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base, groups = _preset(preset_name, overrides)
    runs = plan(out, base, groups)
    vehicle4 = {j.name for j in (*runs.linear, *runs.trained)}

    def on_outcome(outcome: JobOutcome) -> None:  # a kind of predecessors may be complete
        if outcome.job.name in vehicle4 and outcome.status != "failed":  # (or was before)
            write_results(out, runs)

    run_all(runs.jobs(), "paper-learner FH-DDPG", backend, workers, quiet, on_outcome)
    return write_results(out, runs)


def _kinds(runs: PaperPlan) -> tuple[tuple[str, list[Job]], ...]:
    return (("lqr", runs.linear), ("trained", runs.trained))


def training_status(runs: PaperPlan) -> dict[str, list[str]]:
    """Predecessor kind -> ``"run: done/total steps"`` of its unfinished runs (vehicle 4's
    and, behind trained predecessors, the chain's); empty lists where every run finished."""
    status: dict[str, list[str]] = {}
    for predecessors, jobs in _kinds(runs):
        needed = jobs if predecessors == "lqr" else [*(j for c in runs.chain for j in c), *jobs]
        status[predecessors] = [
            f"{j.name}: {RunFolder(j.out_dir).steps_done()}/"
            f"{steps_total(TrainSpec.from_dict(j.spec))} steps"
            for j in needed
            if cached_summary(j) is None
        ]
    return status


def write_results(out: Path, runs: PaperPlan) -> dict[str, Any]:
    """``table.csv`` / ``table.md`` from the finished runs (columns in docs/paper-learner.md):
    one row per SSDP for each kind of predecessors whose runs have all finished; nothing
    (an empty dict) while neither has."""
    status = training_status(runs)
    if all(status.values()):
        return {}
    spec = TrainSpec.from_dict(runs.linear[0].spec)
    optimum = optimum_returns(spec, SSDPS)
    e = spec.fhddpg_config().episodes_per_step
    rows: list[dict[str, Any]] = []
    diffs = {}
    for predecessors, jobs in _kinds(runs):
        if status[predecessors]:
            continue
        drl = collect_returns([Path(j.out_dir) for j in jobs])  # finished: status above
        for ssdp in SSDPS:
            means = drl[ssdp].mean(axis=1)
            row = {
                "ssdp": ssdp,
                "predecessors": predecessors,
                "episodes_per_step": e,
                "seeds": int(means.size),
                "average": float(means.mean()),
                "std_err": float(means.std(ddof=1)) if means.size > 1 else 0.0,
                "optimum": float(optimum[ssdp].mean()),
                "paper": TABLE6[ssdp][6],
            }
            row.update({f"run{i + 1}": float(m) for i, m in enumerate(means)})
            rows.append(row)
        diffs[predecessors] = mean_interval((drl["P5"] - drl["P4"]).mean(axis=1))
    columns = list(rows[0]) + [k for r in rows for k in r if k not in rows[0]]
    write_csv(out / "table.csv", rows, list(dict.fromkeys(columns)))
    atomic_write_text(out / "table.md", _markdown(rows, diffs, optimum, spec, status))
    _write_convergence(out, runs, [k for k, left in status.items() if not left])
    return {"rows": rows, "p5_minus_p4": {k: v.to_dict() for k, v in diffs.items()}}


def _write_convergence(out: Path, runs: PaperPlan, kinds: Sequence[str]) -> None:
    """Fig 4 of vehicle 4's finished runs: one curve per SSDP and kind of predecessors (of
    ``kinds``), the runs of every seed group numbered by seed."""
    rows: list[dict[str, Any]] = []
    for predecessors, jobs in _kinds(runs):
        if predecessors not in kinds:
            continue
        seeds = sorted(s for j in jobs for s in TrainSpec.from_dict(j.spec).seeds)
        for j in jobs:
            for r in read_rows(RunFolder(j.out_dir).convergence):
                label = f"{r['ssdp']}, {predecessors} predecessors"
                rows.append({**r, "ssdp": label, "run": seeds.index(int(r["seed"])) + 1})
    csv = write_csv(out / "fig4_convergence.csv", rows, list(rows[0]))
    fig4_convergence(csv, out / "fig4_convergence.png")


def _markdown(
    rows: list[dict],
    diffs: Mapping[str, Any],
    optimum: Mapping,
    spec: TrainSpec,
    status: Mapping[str, list[str]],
) -> str:
    head = ["SSDP", "predecessors", "E", "seeds", "average", "std err (seeds)", "optimum", "paper"]
    cells = [
        [
            r["ssdp"],
            r["predecessors"],
            str(r["episodes_per_step"]),
            str(r["seeds"]),
            f"{r['average']:.4f}",
            f"{r['std_err']:.4f}",
            f"{r['optimum']:.4f}",
            f"{r['paper']:.4f}",
        ]
        for r in rows
    ]
    opt = float((optimum["P5"] - optimum["P4"]).mean())
    lines = [
        "# Table 6's deciding contrast with the paper's learner",
        "",
        f"Vehicle 4, the `paper` FH-DDPG settings (Table 2), {spec.eval_episodes} test "
        f"episodes (seed {spec.eval_seed}). std err = sample std across seeds (the paper's "
        "Std Error); optimum = each SSDP's optimum behind clipped-LQR(P4) predecessors.",
        "",
        *markdown_table(head, cells),
        "",
        "Paired P5 - P4 across seeds (95 % t-interval): "
        + "; ".join(f"{k} predecessors {v}" for k, v in diffs.items())
        + f". At the optimum: {opt:+.1e}; the paper: {TABLE6['P5'][6] - TABLE6['P4'][6]:+.4f}.",
    ]
    for predecessors, left in status.items():
        if left:
            lines += ["", f"Still training ({predecessors} predecessors): " + "; ".join(left) + "."]
    return "\n".join(lines) + "\n"
