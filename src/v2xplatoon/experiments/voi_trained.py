"""``v2xplatoon analyze best-linear DIR``: the value of information where Table 6 lives.

Table 6 measures vehicle 4 behind *trained* predecessors, where the exact optima of the
linear platoon (``linear.md``) do not apply. Here each SSDP gets its best time-varying
linear feedback behind seed ``s``'s trained vehicles 1-3
(:mod:`v2xplatoon.control.fitted_linear`): fitted on episodes of the validation seed
(:data:`~v2xplatoon.seeds.VALIDATION_SEED`), scored on the run's own test episodes, paired
with its FH-DDPG members and with clipped LQR(P4) behind the same predecessors. SSDPs that
observe vehicle 5 (P6) are left out: vehicle 5 reacts to vehicle 4, so what P6 sees of it is
not fixed by the recorded episodes.

Files (in ``DIR``, published with the table): ``voi_trained.csv`` (one row per SSDP and
seed) and ``voi_trained.md`` (means across seeds and the paired SSDP - P4 intervals).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.fitted_linear import (
    ExogenousEpisodes,
    exogenous_episodes,
    fit_linear_feedback,
)
from v2xplatoon.control.lqr import LinearController, lqr_controller
from v2xplatoon.experiments.common import collect_returns, one_torch_thread
from v2xplatoon.experiments.optimum import VEHICLE4_SSDPS
from v2xplatoon.experiments.tables import markdown_table
from v2xplatoon.io import atomic_write_text, write_csv
from v2xplatoon.runs.folder import RUNS
from v2xplatoon.runs.spec import TrainSpec, read_spec
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.evaluation import evaluate_task, test_leader_inputs
from v2xplatoon.sim.rollout import Trajectory, rollout
from v2xplatoon.sim.ssdp import SSDP, get_ssdp
from v2xplatoon.stats import mean_interval

__all__ = [
    "record_trajectory",
    "exogenous",
    "record_episodes",
    "best_linear_rows",
    "best_linear_markdown",
    "run_best_linear",
]

Array = np.ndarray


class _Zero:
    """Applies 0 m/s^2 whatever it observes (the fitted vehicle while the others are recorded)."""

    def __init__(self, ssdp: SSDP) -> None:
        self.ssdp = ssdp

    def act(self, obs: Array, k: int) -> Array:
        return np.zeros(obs.shape[0])


def record_trajectory(task: Any, episodes: int, seed: int) -> Trajectory:
    """The platoon of ``task`` on ``episodes`` episodes of ``seed``, its vehicle applying 0."""
    if task.channel is not None:
        raise ValueError("channel: best-linear fits need a perfect channel (channel = none)")
    p = task.params
    inputs = test_leader_inputs(task.leader, episodes, p.horizon, seed)
    return rollout(p, {**task.controllers, task.vehicle: _Zero(task.ssdp)}, inputs)


def exogenous(traj: Trajectory, ssdp: SSDP, vehicle: int) -> ExogenousEpisodes:
    """What ``vehicle`` observes on ``ssdp`` of the others in a recorded ``traj``: fixed by the
    episodes when ``ssdp`` sees no follower (``ValueError`` when it does)."""
    if any(f.vehicles == "followers" for f in ssdp.fields):
        raise ValueError(
            f"ssdp: {ssdp.name} observes followers, which react to the fitted vehicle; "
            "its episodes cannot be recorded once"
        )
    leader = traj.inputs[:, :, 0].T  # (B, K): no plan is broadcast in Table 6's setting
    return exogenous_episodes(traj, leader, ssdp, vehicle)


def record_episodes(task: Any, episodes: int, seed: int) -> ExogenousEpisodes:
    """What ``task.vehicle`` observes of the others on ``episodes`` episodes of ``seed``."""
    return exogenous(record_trajectory(task, episodes, seed), task.ssdp, task.vehicle)


def _vehicle4_folders(root: Path) -> dict[str, Path]:
    """SSDP -> the run folder that trained vehicle 4 on it behind trained predecessors."""
    out: dict[str, Path] = {}
    for d in sorted((root / RUNS).glob("vehicle4_*")):
        if not (d / "config.json").exists():
            continue
        spec = read_spec(d)
        if spec.others:  # the linear-platoon run has none
            for s in spec.ssdps:
                out.setdefault(s, d)
    return out


def best_linear_rows(
    root: str | Path,
    fit_episodes: int = 2000,
    ssdps: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per SSDP and training seed: FH-DDPG, the fitted linear feedback and clipped
    LQR(P4), each the mean over the run's test episodes, behind that seed's predecessors."""
    folders = _vehicle4_folders(Path(root))
    if "P4" not in folders:
        raise ValueError(
            f"analyze: {root} has no finished vehicle-4 P4 run behind trained predecessors "
            f"({RUNS}/vehicle4_P4 of a `reproduce platoon` results folder)"
        )
    wanted = [
        s
        for s in (ssdps or VEHICLE4_SSDPS)
        if s in folders and not any(f.vehicles == "followers" for f in get_ssdp(s).fields)
    ]
    rows: list[dict[str, Any]] = []
    # per set of predecessors and seed: one recorded roll-out, one LQR(P4) score
    recorded: dict[tuple[str, int], Trajectory] = {}
    lqr_of: dict[tuple[str, int, int, int], float] = {}
    for ssdp in wanted:
        spec: TrainSpec = read_spec(folders[ssdp])
        drl = collect_returns([folders[ssdp]])[ssdp]  # (seeds, episodes), by seed
        for n, seed in enumerate(sorted(spec.seeds)):
            if progress is not None:
                progress(f"{ssdp} seed {seed}")
            task = spec.task(ssdp, seed)
            p = task.params
            key = (repr(sorted(spec.others.items())), seed)
            if key not in recorded:
                recorded[key] = record_trajectory(task, fit_episodes, VALIDATION_SEED)
            fit = fit_linear_feedback(
                exogenous(recorded[key], task.ssdp, task.vehicle),
                p,
                lqr_controller(p, task.vehicle, ssdp).gains,
            )
            ctrl = LinearController(task.ssdp, task.vehicle, fit.gains, p.u_min, p.u_max)
            fitted = evaluate_task(task, ctrl, spec.eval_episodes, spec.eval_seed).returns
            test = (*key, spec.eval_episodes, spec.eval_seed)
            if test not in lqr_of:
                lqr = lqr_controller(p, task.vehicle, "P4")
                lqr_of[test] = float(
                    evaluate_task(task, lqr, spec.eval_episodes, spec.eval_seed).returns.mean()
                )
            rows.append(
                {
                    "ssdp": ssdp,
                    "seed": seed,
                    "fhddpg": float(drl[n].mean()),
                    "best_linear": float(fitted.mean()),
                    "lqr_p4": lqr_of[test],
                    "best_linear_fit": fit.fit_return,
                    "fit_iterations": fit.iterations,
                    "fit_episodes": fit_episodes,
                    "fit_seed": VALIDATION_SEED,
                    "test_episodes": spec.eval_episodes,
                    "test_seed": spec.eval_seed,
                }
            )
    return rows


def best_linear_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """``voi_trained.md`` from the rows of :func:`best_linear_rows` (or of ``voi_trained.csv``)."""
    floats = ("fhddpg", "best_linear", "lqr_p4")
    rows = [{**r, **{k: float(r[k]) for k in floats}} for r in rows]
    by: dict[str, dict[Any, Mapping[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["ssdp"], {})[r["seed"]] = r
    base = by["P4"]
    head = [
        "SSDP",
        "seeds",
        "FH-DDPG",
        "best linear",
        "LQR (P4)",
        "FH-DDPG - P4",
        "best linear - P4",
    ]
    cells = []
    for s, per in by.items():
        seeds = sorted(set(per) & set(base))
        cell = [s, str(len(seeds))]
        for key in ("fhddpg", "best_linear", "lqr_p4"):
            cell.append(f"{np.mean([per[x][key] for x in seeds]):.4f}")
        for key in ("fhddpg", "best_linear"):
            if s == "P4":
                cell.append("")
                continue
            iv = mean_interval([per[x][key] - base[x][key] for x in seeds])
            # the references differ by ~1e-5: four decimals would print them as 0
            fmt = "+.4f" if key == "fhddpg" else "+.1e"
            cell.append(f"{iv.mean:{fmt}} [{iv.low:{fmt}}, {iv.high:{fmt}}]")
        cells.append(cell)
    r0 = rows[0]
    lines = [
        "# The value of information behind the trained predecessors",
        "",
        f"Vehicle 4 behind each training seed's trained vehicles 1-3 (Table 6's setting). "
        f"best linear = the SSDP's best time-varying linear feedback, fitted on "
        f"{r0['fit_episodes']} episodes of the validation seed ({r0['fit_seed']}) and scored "
        f"on the {r0['test_episodes']} test episodes (seed {r0['test_seed']}) that score "
        "FH-DDPG; LQR (P4) = clipped LQR(P4) behind the same predecessors. Means across "
        "seeds; differences paired by seed (95 % t-interval across seeds). P6 is left out: "
        "vehicle 5 reacts to vehicle 4.",
        "",
        *markdown_table(head, cells),
        "",
    ]
    return "\n".join(lines)


def run_best_linear(
    root: str | Path, fit_episodes: int = 2000, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Write ``voi_trained.csv`` and ``voi_trained.md`` into the platoon results folder."""
    out = Path(root)
    with one_torch_thread():
        rows = best_linear_rows(out, fit_episodes, progress=progress)
    write_csv(out / "voi_trained.csv", rows, list(rows[0]))
    atomic_write_text(out / "voi_trained.md", best_linear_markdown(rows))
    return {"rows": rows}
