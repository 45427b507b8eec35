"""Every file and folder name of a run folder and of a results folder, in one place.

A training run (``v2xplatoon train``, or one job of a reproduction) owns one
folder (docs/experiments.md §6)::

    config.json               the resolved spec (checked on resume)
    checkpoints/step_KKK.pt   every member's weights after step KKK (written atomically)
    checkpoints/pass2_step_KKK.pt  the same for pass 2 (``start_states="rollout"``)
    metrics.csv               per step and member: critic loss, actor objective, mean Q
    progress.json             steps done / total (read by progress bars)
    convergence.csv           Fig 4 data, measured while step 0 trains
    policies/SSDP_seedS.pt    each member's trained time-indexed actors and critics
    eval_returns.csv          per-episode returns of every member on the common test set
    eval.json                 per-member summary (mean, std, safety, string stability)
    job.json                  written by the backend once the job has finished
    error.txt                 the traceback of a job that failed

A reproduction's results folder holds its tables and figures at the top and
the run folders under ``runs/``::

    runs/P1-P2-P3_seeds0-1-2-3-4   a two-vehicle FH-DDPG ensemble (one per preset group)
    runs/ddpg                      the two-vehicle DDPG baseline
    runs/vehicle{j}_P4             platoon chain 1-5: follower j under P4
    runs/vehicle4_PF2-PLF-TPF      platoon: vehicle 4 under other SSDPs (one folder per group)
    runs/vehicle4_linear           platoon: vehicle 4 under every SSDP, linear platoon
    runs/ablation-{row}            one row of the platoon ablation

Nothing here knows what a spec means; :mod:`v2xplatoon.runs.spec` reads
``config.json`` into a :class:`~v2xplatoon.runs.spec.TrainSpec`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.io import atomic_write, atomic_write_json, read_json, read_rows, write_csv

__all__ = [
    "RunFolder",
    "member_name",
    "ensemble_run_name",
    "vehicle_run_name",
    "run_dir",
    "finished_runs",
    "CONFIG",
    "EVAL_SUMMARY",
    "JOB_MARKER",
    "JOB_ERROR",
    "REFERENCE_RETURNS",
    "RUNS",
    "DDPG_RUN",
]

CONFIG = "config.json"
CHECKPOINTS = "checkpoints"
METRICS = "metrics.csv"
PROGRESS = "progress.json"
CONVERGENCE = "convergence.csv"
POLICIES = "policies"
EVAL_RETURNS = "eval_returns.csv"
EVAL_SUMMARY = "eval.json"
JOB_MARKER = "job.json"
JOB_ERROR = "error.txt"
REFERENCE_RETURNS = "returns.csv"
"""Per-episode returns of a reference-controller job (:mod:`v2xplatoon.runs.jobs`)."""

RUNS = "runs"
"""Sub-folder of a results folder holding its run folders."""
DDPG_RUN = "ddpg"

METRIC_COLUMNS = (
    "k",
    "member",
    "ssdp",
    "seed",
    "critic_loss",
    "actor_objective",
    "q_mean",
    "episodes",
    "seconds",
)
PASS_COLUMN = "pass"
"""Extra ``metrics.csv`` column (1 or 2) of two-pass runs (``start_states="rollout"``)."""
CONVERGENCE_COLUMNS = ("ssdp", "run", "seed", "episode", "performance")
EVAL_RETURN_COLUMNS = ("ssdp", "seed", "run", "episode", "return")


def member_name(ssdp: str, seed: int) -> str:
    """File stem of an ensemble member, e.g. ``P3_seed0``."""
    return f"{ssdp}_seed{seed}"


def ensemble_run_name(ssdps: Sequence[str], seeds: Sequence[int]) -> str:
    """Run folder name of an ensemble, e.g. ``P1-P2-P3_seeds0-1-2-3-4``."""
    return "-".join(ssdps) + "_seeds" + "-".join(map(str, seeds))


def vehicle_run_name(vehicle: int | str, what: str = "P4") -> str:
    """Run folder name of a platoon stage: ``vehicle{j}_P4`` or e.g. ``vehicle4_TPLF-P5``."""
    return f"vehicle{vehicle}_{what}"


def run_dir(results: str | Path, name: str) -> Path:
    """The folder of run ``name`` inside a results folder."""
    return Path(results) / RUNS / name


def finished_runs(results: str | Path) -> list[Path]:
    """Every finished FH-DDPG run folder under ``results`` (config.json with a spec, eval.json)."""
    return sorted(
        p.parent
        for p in Path(results).rglob(CONFIG)
        if (p.parent / EVAL_SUMMARY).exists() and "spec" in read_json(p)
    )


class RunFolder:
    """The files of the run folder ``root``: their paths and readers/writers of their formats.

    Attributes ``config``, ``metrics``, ``progress``, ``convergence``,
    ``eval_returns``, ``eval_summary``, ``job_marker`` and ``job_error`` are the
    paths of the files of the same names in the module docstring.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.config = self.root / CONFIG
        self.metrics = self.root / METRICS
        self.progress = self.root / PROGRESS
        self.convergence = self.root / CONVERGENCE
        self.eval_returns = self.root / EVAL_RETURNS
        self.eval_summary = self.root / EVAL_SUMMARY
        self.job_marker = self.root / JOB_MARKER
        self.job_error = self.root / JOB_ERROR

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r})"

    def checkpoint(self, k: int, second_pass: bool = False) -> Path:
        """``checkpoints/step_KKK.pt`` of step ``k`` (``pass2_step_KKK.pt`` of pass 2)."""
        prefix = "pass2_" if second_pass else ""
        return self.root / CHECKPOINTS / f"{prefix}step_{k:03d}.pt"

    def policy(self, ssdp: str, seed: int) -> Path:
        """``policies/SSDP_seedS.pt`` of member ``(ssdp, seed)``."""
        return self.root / POLICIES / f"{member_name(ssdp, seed)}.pt"

    # --- config.json --------------------------------------------------------------------
    def read_config(self) -> dict[str, Any]:
        """``config.json``; ``ValueError`` when the folder is not a run folder."""
        if not self.config.exists():
            raise ValueError(f"{self.root}: not a run folder (no {CONFIG})")
        data = read_json(self.config)
        if not isinstance(data, dict):
            raise ValueError(f"{self.config}: not a run configuration")
        return data

    def write_config(self, record: Mapping[str, Any]) -> None:
        atomic_write_json(self.config, dict(record))

    # --- checkpoints --------------------------------------------------------------------
    def save_checkpoint(self, k: int, state: Mapping[str, Any], second_pass: bool = False) -> None:
        """Write step ``k``'s weights (of pass 2 when ``second_pass``) atomically."""
        import torch

        atomic_write(self.checkpoint(k, second_pass), lambda fh: torch.save(dict(state), fh))

    def load_checkpoint(self, k: int, second_pass: bool = False) -> dict[str, Any]:
        """Step ``k``'s weights; ``ValueError`` naming the file when it is corrupt."""
        import torch

        path = self.checkpoint(k, second_pass)
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - torch raises many types on corrupt files
            raise ValueError(
                f"checkpoint {path}: unreadable or corrupt ({exc}); delete it to retrain that step"
            ) from None
        if not isinstance(data, dict):
            raise ValueError(f"checkpoint {path}: not a step checkpoint")
        return data

    # --- metrics, progress, convergence -------------------------------------------------
    def read_metrics(self) -> list[dict[str, Any]]:
        """Rows of ``metrics.csv`` (none before the first finished step)."""
        return list(read_rows(self.metrics)) if self.metrics.exists() else []

    def write_metrics(self, rows: Iterable[Mapping[str, Any]], two_pass: bool = False) -> None:
        """``metrics.csv``; ``two_pass`` adds the ``pass`` column."""
        write_csv(
            self.metrics, rows, (*METRIC_COLUMNS, PASS_COLUMN) if two_pass else METRIC_COLUMNS
        )

    def write_progress(self, done: int, total: int) -> None:
        atomic_write_json(self.progress, {"steps_done": done, "steps_total": total})

    def steps_done(self) -> int:
        """Finished steps from ``progress.json``; 0 while it is missing or being replaced."""
        try:
            return int(read_json(self.progress)["steps_done"])
        except (OSError, ValueError, KeyError, TypeError):
            return 0

    def write_convergence(self, rows: Iterable[Mapping[str, Any]]) -> None:
        write_csv(self.convergence, rows, CONVERGENCE_COLUMNS)

    # --- policies -----------------------------------------------------------------------
    def load_policy(self, ssdp: str, seed: int, observes: str | None = None) -> Any:
        """The trained FHDDPGPolicy of member ``(ssdp, seed)``; ``observes`` is the SSDP the
        policy acts on when it differs from the member's name (an age variant, ``P4+age``)."""
        from v2xplatoon.fhddpg.policy import FHDDPGPolicy

        path = self.policy(ssdp, seed)
        if not path.exists():
            raise ValueError(
                f"{self.root}: policy {path.name} is missing (the run has not finished; "
                "rerun `v2xplatoon train` on it)"
            )
        return FHDDPGPolicy.load(path, ssdp=observes or ssdp)

    # --- evaluation ---------------------------------------------------------------------
    def write_eval_returns(
        self, members: Iterable[tuple[str, int, int, NDArray[np.float64]]]
    ) -> None:
        """``eval_returns.csv`` from ``(label, seed, run, returns (episodes,))`` per member."""
        rows = [
            {"ssdp": label, "seed": seed, "run": run, "episode": e, "return": repr(float(r))}
            for label, seed, run, returns in members
            for e, r in enumerate(returns)
        ]
        write_csv(self.eval_returns, rows, EVAL_RETURN_COLUMNS)

    def read_eval_returns(self) -> dict[tuple[str, int], NDArray[np.float64]]:
        """``(label, seed) -> (episodes,)`` returns, episodes in order, members as written."""
        by: dict[tuple[str, int], dict[int, float]] = {}
        for r in read_rows(self.eval_returns):
            by.setdefault((r["ssdp"], int(r["seed"])), {})[int(r["episode"])] = float(r["return"])
        return {key: np.array([eps[e] for e in sorted(eps)]) for key, eps in by.items()}

    def write_eval_summary(self, summary: Mapping[str, Any]) -> None:
        atomic_write_json(self.eval_summary, dict(summary))
