"""Every file and folder name of a run folder and of a results folder, in one place.

A training run (``v2xplatoon train``, or one job of a reproduction) owns one
folder (docs/experiments.md §6)::

    config.json               the resolved spec (checked on resume)
    checkpoints/step_KKK.pt   every member's weights after step KKK (written atomically)
    checkpoints/pass2_step_KKK.pt  the same for pass 2 (``start_states="rollout"``)
    metrics.csv               per step and member: critic loss, actor objective, mean Q
                              (and the updates used, with an adaptive budget)
    progress.json             steps done / total (read by progress bars)
    convergence.csv           Fig 4 data, measured while step 0 trains
    step_curves.csv           learning curves of the steps in ``curve_steps`` (if any)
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

Every folder a command writes (``train --out``, ``reproduce ... --out``) also holds,
managed by :func:`claim_folder`::

    .folder.json              the command and settings that made the folder
    .lock                     locked (``flock``) by the command writing it; holds its pid

Nothing here knows what a spec means; :mod:`v2xplatoon.runs.spec` reads
``config.json`` into a :class:`~v2xplatoon.runs.spec.TrainSpec`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.io import (
    atomic_write,
    atomic_write_json,
    load_torch,
    output_error,
    read_json,
    read_rows,
    write_csv,
)

__all__ = [
    "RunFolder",
    "claim_folder",
    "FOLDER_MARKER",
    "LOCK",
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
STEP_CURVES = "step_curves.csv"
POLICIES = "policies"
EVAL_RETURNS = "eval_returns.csv"
EVAL_SUMMARY = "eval.json"
JOB_MARKER = "job.json"
JOB_ERROR = "error.txt"
REFERENCE_RETURNS = "returns.csv"
"""Per-episode returns of a reference-controller job (:mod:`v2xplatoon.runs.jobs`)."""

RUNS = "runs"
"""Sub-folder of a results folder holding its run folders."""
FOLDER_MARKER = ".folder.json"
"""The command and settings that made a results or run folder (:func:`claim_folder`)."""
LOCK = ".lock"
"""Locked by the command writing the folder (:func:`claim_folder`)."""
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
UPDATES_COLUMN = "updates"
"""Extra ``metrics.csv`` column of runs with ``budget="adaptive"``: the updates the member
used at the step (at most ``episodes``, docs/fhddpg.md §16)."""
CONVERGENCE_COLUMNS = ("ssdp", "run", "seed", "episode", "performance")
STEP_CURVE_COLUMNS = ("ssdp", "run", "seed", "step", "episode", "performance", "lqr")
"""``step_curves.csv``: return-to-go from step ``step``'s evaluation states, of the member
and of clipped LQR from the same states (``TrainSpec.curve_steps``)."""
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

    Attributes ``config``, ``metrics``, ``progress``, ``convergence``, ``step_curves``,
    ``eval_returns``, ``eval_summary``, ``job_marker`` and ``job_error`` are the
    paths of the files of the same names in the module docstring.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.config = self.root / CONFIG
        self.metrics = self.root / METRICS
        self.progress = self.root / PROGRESS
        self.convergence = self.root / CONVERGENCE
        self.step_curves = self.root / STEP_CURVES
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
        path = self.checkpoint(k, second_pass)
        data = load_torch(path, "checkpoint", "delete it to retrain that step")
        if not isinstance(data, dict):
            raise ValueError(
                f"checkpoint {path}: not a step checkpoint; delete it to retrain that step"
            )
        return data

    # --- metrics, progress, convergence -------------------------------------------------
    def read_metrics(self) -> list[dict[str, Any]]:
        """Rows of ``metrics.csv`` (none before the first finished step)."""
        return list(read_rows(self.metrics)) if self.metrics.exists() else []

    def write_metrics(
        self, rows: Iterable[Mapping[str, Any]], two_pass: bool = False, updates: bool = False
    ) -> None:
        """``metrics.csv``; ``updates`` adds the ``updates`` column, ``two_pass`` the ``pass``
        column."""
        columns = (*METRIC_COLUMNS, *([UPDATES_COLUMN] if updates else []))
        write_csv(self.metrics, rows, (*columns, PASS_COLUMN) if two_pass else columns)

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

    def write_step_curves(self, rows: Iterable[Mapping[str, Any]]) -> None:
        write_csv(self.step_curves, rows, STEP_CURVE_COLUMNS)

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


# --- which command owns a folder ------------------------------------------------------------
_TABLES = {
    "table3.md": "reproduce two-vehicle",
    "table6.md": "reproduce platoon",
    "table.md": "reproduce paper-learner",
    "channel.md": "reproduce channel",
    "ablation.md": "reproduce platoon-ablation",
    "drive_cycles.md": "reproduce drive-cycles",
    "emergency_braking.md": "reproduce emergency-braking",
}
"""The top-level table of each reproduction (evidence of who wrote an unmarked folder)."""
_RUN_NAMES = (
    (re.compile(r"^ddpg$|_seeds\d"), "reproduce two-vehicle"),
    (re.compile(r"^ablation-"), "reproduce platoon-ablation"),
    (re.compile(r"^vehicle\d+_.*_s\d+(-\d+)?$"), "reproduce paper-learner"),
    (re.compile(r"^vehicle\d+_"), "reproduce platoon"),
    (re.compile(r"^q[\d.]+_d\d+_b[\d.]+$"), "reproduce channel"),
)
"""Run-folder names under ``runs/`` of each reproduction, most specific first."""


def _made_by(root: Path) -> set[str]:
    """Commands whose files an unmarked folder holds: ``train`` for a top-level
    ``config.json``, a reproduction for its table or its run-folder names under ``runs/``."""
    found = {cmd for name, cmd in _TABLES.items() if (root / name).exists()}
    if (root / CONFIG).exists():
        found.add("train")
    if (root / RUNS).is_dir():
        for run in (root / RUNS).iterdir():
            found.update(next(([c] for rx, c in _RUN_NAMES if rx.search(run.name)), []))
    if (root / "platoon" / RUNS).is_dir():  # drive-cycles trains its platoon in OUT/platoon
        found.add("reproduce drive-cycles")
    return found


def _check_marker(root: Path, command: str, settings: Mapping[str, Any], compare: bool) -> None:
    """Refuse a folder made by another command (or, with ``compare``, other settings); write
    the marker into a new folder, or into an unmarked one whose files ``command`` writes."""
    marker = root / FOLDER_MARKER
    record = {"command": command, "settings": dict(settings)}
    if marker.exists():
        old = read_json(marker)
        if not isinstance(old, dict) or "command" not in old:
            raise ValueError(f"{marker}: not a folder marker; delete it to adopt the folder")
        if old["command"] != command:
            raise ValueError(
                f"{root}: written by `v2xplatoon {old['command']}`, not `v2xplatoon {command}`; "
                "use another --out folder"
            )
        before = old.get("settings", {})
        diff = sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k))
        if compare and diff:
            shown = ", ".join(f"{k} {before.get(k)!r} (now {settings.get(k)!r})" for k in diff)
            raise ValueError(
                f"{root}: written by `v2xplatoon {command}` with other settings: {shown}; "
                "use another --out folder"
            )
        return
    others = sorted(_made_by(root) - {command})
    if others:
        raise ValueError(
            f"{root}: holds the files of `v2xplatoon {others[0]}`, not `v2xplatoon {command}`; "
            "use another --out folder"
        )
    atomic_write_json(marker, record)


def _lock(root: Path) -> Any:
    """The open, exclusively locked ``LOCK`` file of ``root`` (it records our pid)."""
    import fcntl

    path = root / LOCK
    try:
        fh = open(path, "a+")  # noqa: SIM115 - held open for the command's lifetime
    except OSError as exc:
        raise output_error(path, exc) from None
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        fh.seek(0)
        holder = fh.read().strip() or "unknown"
        fh.close()
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise ValueError(
                f"{root}: another v2xplatoon command is writing this folder (pid {holder}); "
                "wait for it to finish or use another --out folder"
            ) from None
        raise output_error(path, exc) from None
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
    except OSError as exc:
        fh.close()
        raise output_error(path, exc) from None
    return fh


@contextlib.contextmanager
def claim_folder(
    root: str | Path, command: str, settings: Mapping[str, Any], compare: bool = True
) -> Iterator[Path]:
    """Hold the output folder ``root`` of ``command`` for the ``with`` block.

    Creates the folder, locks it against a second writer (``flock`` on ``.lock``: the
    kernel releases it when this process ends, crashed or not) and checks
    ``.folder.json``: a folder made by another command, or with ``compare`` by other
    ``settings`` (JSON-able), is refused, so results never mix. A folder without the
    marker (made before it existed) is adopted when its files are those ``command``
    writes. Every refusal is a one-line ``ValueError`` naming the folder.
    """
    path = Path(root)
    if not str(root).strip():
        raise ValueError("--out: needs a folder name, got an empty string")
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path}: is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(path, exc) from None
    fh = _lock(path)
    try:
        _check_marker(path, command, settings, compare)
        yield path
    finally:
        fh.close()  # releases the lock
