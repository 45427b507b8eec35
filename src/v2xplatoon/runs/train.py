"""Training runs as folders that survive interruption (issue 3 item 4).

A run trains one FH-DDPG ensemble - every ``(ssdp, seed)`` of a
:class:`TrainSpec` for one follower - and owns one folder::

    config.json                the resolved spec (checked on resume)
    checkpoints/step_KKK.pt    weights of every member after step KKK (atomic)
    metrics.csv                per step and member: critic loss, actor objective, mean Q
    progress.json              steps done / total (read by progress bars)
    convergence.csv            Fig 4 data, measured while step 0 trains
    policies/SSDP_seedS.pt     each member's trained time-indexed actors and critics
    eval_returns.csv           per-episode returns of every member on the common test set
    eval.json                  per-member summary (mean, std, safety, string stability)
    q_scatter.csv, trajectory.csv   Fig 5 and Fig 6 data

Rerunning :func:`train_run` on the same folder resumes after the last finished
step and ends with the same files as an uninterrupted run (each step's
randomness is derived from ``(seed, k)``). A folder holding another spec, or a
corrupt checkpoint, raises ``ValueError``: never a silent restart.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.sim.evaluation import evaluate_task, test_leader_inputs
from v2xplatoon.io import atomic_write, atomic_write_json, read_json, read_rows, write_csv
from v2xplatoon.sim.params import (
    PlatoonParams,
    from_dict,
    paper_platoon,
    reject_unknown_keys,
    two_vehicle,
)
from v2xplatoon.sim.rollout import Controller, rollout

__all__ = [
    "TrainSpec",
    "load_spec",
    "train_run",
    "load_policies",
    "evaluate_run_dir",
    "SPEC_VERSION",
]

SPEC_VERSION = 1
SCENARIOS = ("two-vehicle", "platoon")


@dataclass(frozen=True)
class TrainSpec:
    """What one training run does (``v2xplatoon train --config FILE.toml``).

    TOML layout: top-level keys below, plus tables ``[params]`` (PlatoonParams
    overrides), ``[fhddpg]`` (FHDDPGConfig fields, e.g. ``episodes_per_step``)
    and ``[others]`` (``vehicle = "run folder"`` of trained other followers).
    """

    scenario: str = "two-vehicle"
    """``"two-vehicle"`` or ``"platoon"`` (the paper's 5-follower platoon)."""
    vehicle: int | None = None
    """Controlled follower; default 1 (two-vehicle) or 4 (platoon)."""
    ssdps: tuple[str, ...] = ("P3",)
    """SSDPs to train (one ensemble member per SSDP and seed)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds (>= 0)."""
    leader_std: float = 1.0
    """Std of the leader's Gaussian input [m/s^2]."""
    params: dict[str, Any] = field(default_factory=dict)
    """Overrides of the scenario's PlatoonParams (e.g. ``horizon``)."""
    fhddpg: dict[str, Any] = field(default_factory=dict)
    """FHDDPGConfig fields; unset fields keep the paper's Table 2 defaults."""
    others: dict[str, str] = field(default_factory=dict)
    """Follower index -> run folder of its trained policies (matched by seed); followers not
    listed run clipped LQR on P4."""
    eval_episodes: int = 200
    """Test episodes per member (paper: 200)."""
    eval_seed: int = 2022
    """Seed of the common test set: the same episodes for every SSDP, seed and reference."""
    convergence_episodes: int = 10
    """Test episodes of each Fig 4 point (paper: 10)."""
    threads: int = 0
    """torch threads for this run (0: leave the process default)."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario: must be one of {list(SCENARIOS)}, got {self.scenario!r}")
        if not self.ssdps:
            raise ValueError("ssdps: needs at least one SSDP")
        if not self.seeds or any(not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ValueError(f"seeds: needs integers >= 0, got {list(self.seeds)}")
        if len(set(self.seeds)) != len(self.seeds) or len(set(self.ssdps)) != len(self.ssdps):
            raise ValueError("seeds/ssdps: entries must be unique")
        for name in ("eval_episodes", "convergence_episodes"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {getattr(self, name)!r}")
        if not isinstance(self.threads, int) or self.threads < 0:
            raise ValueError(f"threads: must be an integer >= 0, got {self.threads!r}")
        self.fhddpg_config()  # validates the table
        self.platoon_params()
        self.task(self.ssdps[0], self.seeds[0], check_others=False)  # validates vehicle/SSDPs
        for s in self.ssdps[1:]:
            self.task(s, self.seeds[0], check_others=False)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainSpec:
        """Build from a dict (TOML); unknown keys rejected, lists become tuples."""
        reject_unknown_keys(cls, data, "train config")
        conv = dict(data)
        for key in ("ssdps", "seeds"):
            if key in conv:
                conv[key] = tuple(conv[key])
        if "others" in conv:
            conv["others"] = {str(k): str(v) for k, v in conv["others"].items()}
        return cls(**conv)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = dataclasses.asdict(self)
        out["ssdps"], out["seeds"] = list(self.ssdps), list(self.seeds)
        return out

    def platoon_params(self) -> PlatoonParams:
        """The scenario preset with ``params`` overrides applied."""
        base = two_vehicle() if self.scenario == "two-vehicle" else paper_platoon()
        return from_dict({**base.to_dict(), **self.params})

    def fhddpg_config(self) -> Any:
        """The validated FHDDPGConfig."""
        from v2xplatoon.fhddpg.config import FHDDPGConfig

        return FHDDPGConfig.from_dict(self.fhddpg)

    @property
    def controlled(self) -> int:
        """The controlled follower's index."""
        if self.vehicle is not None:
            return self.vehicle
        return 1 if self.scenario == "two-vehicle" else 4

    def task(self, ssdp: str, seed: int, check_others: bool = True) -> Any:
        """The VehicleTask of member ``(ssdp, seed)``, other followers resolved for ``seed``."""
        from v2xplatoon.scenarios import make_task
        from v2xplatoon.control.lqr import default_controllers

        p = self.platoon_params()
        others: dict[int, Controller] = dict(default_controllers(p, None))
        if check_others:
            for key, folder in self.others.items():
                others[int(key)] = policy_for_seed(folder, seed, int(key))
        return make_task(
            self.scenario,
            ssdp=ssdp,
            vehicle=self.controlled,
            params=p,
            controllers={j: c for j, c in others.items() if j != self.controlled},
            leader_std=self.leader_std,
        )

    @property
    def members(self) -> list[tuple[str, int]]:
        """``(ssdp, seed)`` of every member, SSDP-major."""
        return [(s, seed) for s in self.ssdps for seed in self.seeds]


def load_spec(path: str | Path) -> TrainSpec:
    """Read a TOML (or JSON) train config; errors name the file and the field."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"config: {p} does not exist")
    try:
        data = tomllib.loads(p.read_text()) if p.suffix != ".json" else json.loads(p.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"config: {p} is not valid TOML/JSON ({exc})") from None
    try:
        return TrainSpec.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"config {p}: {exc}") from None
    except TypeError as exc:
        raise ValueError(f"config {p}: {exc}") from None


def member_name(ssdp: str, seed: int) -> str:
    """File stem of a member, e.g. ``P3_seed0``."""
    return f"{ssdp}_seed{seed}"


def load_policies(run_dir: str | Path) -> dict[tuple[str, int], Any]:
    """Every trained member policy of a finished run: ``(ssdp, seed) -> FHDDPGPolicy``."""
    from v2xplatoon.fhddpg.policy import FHDDPGPolicy

    root = Path(run_dir)
    spec = _read_spec(root)
    out = {}
    for ssdp, seed in spec.members:
        path = root / "policies" / f"{member_name(ssdp, seed)}.pt"
        if not path.exists():
            raise ValueError(
                f"{root}: policy {path.name} is missing (the run has not finished; "
                "rerun `v2xplatoon train` on it)"
            )
        out[(ssdp, seed)] = FHDDPGPolicy.load(path, ssdp=ssdp)
    return out


def policy_for_seed(run_dir: str | Path, seed: int, vehicle: int) -> Any:
    """The policy of follower ``vehicle`` trained with ``seed`` in ``run_dir``."""
    root = Path(run_dir)
    spec = _read_spec(root)
    if spec.controlled != vehicle:
        raise ValueError(f"others: {root} trained vehicle {spec.controlled}, not {vehicle}")
    if seed not in spec.seeds:
        raise ValueError(f"others: {root} has no run with seed {seed} (seeds {list(spec.seeds)})")
    pols = load_policies(root)
    ssdp = "P4" if "P4" in spec.ssdps else spec.ssdps[0]
    return pols[(ssdp, seed)]


def _read_spec(root: Path) -> TrainSpec:
    cfg = root / "config.json"
    if not cfg.exists():
        raise ValueError(f"{root}: not a run folder (no config.json)")
    data = read_json(cfg)
    if data.get("version") != SPEC_VERSION:
        raise ValueError(f"{cfg}: written by another version ({data.get('version')})")
    return TrainSpec.from_dict(data["spec"])


def _check_or_write_spec(root: Path, spec: TrainSpec) -> None:
    cfg = root / "config.json"
    record = {
        "version": SPEC_VERSION,
        "spec": spec.to_dict(),
        "fhddpg_resolved": spec.fhddpg_config().to_dict(),
        "params_resolved": spec.platoon_params().to_dict(),
    }
    if cfg.exists():
        old = read_json(cfg)
        if old.get("spec") != record["spec"] or old.get("version") != SPEC_VERSION:
            diff = sorted(
                k
                for k in set(old.get("spec", {})) | set(record["spec"])
                if old.get("spec", {}).get(k) != record["spec"].get(k)
            )
            raise ValueError(
                f"{root}: holds a run with different settings (differs in {diff}); "
                "use another --out folder or delete this one"
            )
        return
    atomic_write_json(cfg, record)


def _save_checkpoint(path: Path, state: Mapping[str, Any]) -> None:
    import torch

    atomic_write(path, lambda fh: torch.save(dict(state), fh))


def _load_checkpoint(path: Path) -> dict[str, Any]:
    import torch

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types on corrupt files
        raise ValueError(
            f"checkpoint {path}: unreadable or corrupt ({exc}); delete it to retrain that step"
        ) from None
    if not isinstance(data, dict):
        raise ValueError(f"checkpoint {path}: not a step checkpoint")
    return data


METRIC_COLUMNS = [
    "k",
    "member",
    "ssdp",
    "seed",
    "critic_loss",
    "actor_objective",
    "q_mean",
    "episodes",
    "seconds",
]


def train_run(
    spec_data: Mapping[str, Any] | TrainSpec,
    out_dir: str | Path,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Train (or resume) the run in ``out_dir`` and evaluate it; the job function.

    ``progress(steps_done, steps_total)`` is called after every finished step.
    Returns per-member summaries.
    """
    import torch

    from v2xplatoon.fhddpg.trainer import FHDDPGTrainer

    spec = spec_data if isinstance(spec_data, TrainSpec) else TrainSpec.from_dict(spec_data)
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    _check_or_write_spec(root, spec)
    if spec.threads:
        torch.set_num_threads(spec.threads)
    cfg = spec.fhddpg_config()
    members = spec.members
    tasks = [spec.task(s, seed) for s, seed in members]
    trainer = FHDDPGTrainer([(t, seed) for t, (_, seed) in zip(tasks, members, strict=True)], cfg)
    ckpt_dir = root / "checkpoints"
    ckpt_dir.mkdir(exist_ok=True)
    metrics = _read_metrics(root)
    for k in sorted(range(trainer.horizon - 1), reverse=True):
        path = ckpt_dir / f"step_{k:03d}.pt"
        if not path.exists():
            break  # backward induction: later checkpoints are useless without this one
        trainer.set_step_state(k, _load_checkpoint(path))
    metrics = [m for m in metrics if int(m["k"]) in trainer.trained_steps]
    total = trainer.horizon - 1
    p = tasks[0].params
    conv_rows: list[dict[str, Any]] = []
    conv_inputs = test_leader_inputs(
        tasks[0].leader, spec.convergence_episodes, p.horizon, spec.eval_seed + 1
    )

    def hook(episode: int, policies: Any) -> None:
        for i, ((ssdp, seed), pol) in enumerate(zip(members, policies, strict=True)):
            ctrls = {**tasks[i].controllers, spec.controlled: pol}
            perf = float(rollout(p, ctrls, conv_inputs).returns(spec.controlled).mean())
            conv_rows.append(
                {
                    "ssdp": ssdp,
                    "run": spec.seeds.index(seed) + 1,
                    "seed": seed,
                    "episode": episode,
                    "performance": perf,
                }
            )

    _write_progress(root, len(trainer.trained_steps), total)
    for k in trainer.pending_steps:
        step = trainer.train_step(k, eval_hook=hook if k == 0 else None)
        _save_checkpoint(ckpt_dir / f"step_{k:03d}.pt", trainer.get_step_state(k))
        for row in step.rows():
            i = int(row["member"])
            metrics.append({**row, "ssdp": members[i][0], "seed": members[i][1]})
        write_csv(root / "metrics.csv", metrics, METRIC_COLUMNS)
        if k == 0:
            write_csv(
                root / "convergence.csv",
                conv_rows,
                ["ssdp", "run", "seed", "episode", "performance"],
            )
        _write_progress(root, len(trainer.trained_steps), total)
        if progress is not None:
            progress(len(trainer.trained_steps), total)
    policies = trainer.policies()
    (root / "policies").mkdir(exist_ok=True)
    for (ssdp, seed), pol in zip(members, policies, strict=True):
        pol.save(root / "policies" / f"{member_name(ssdp, seed)}.pt")
    return _evaluate_members(root, spec, tasks, policies)


def _read_metrics(root: Path) -> list[dict[str, Any]]:
    path = root / "metrics.csv"
    return list(read_rows(path)) if path.exists() else []


def _write_progress(root: Path, done: int, total: int) -> None:
    atomic_write_json(root / "progress.json", {"steps_done": done, "steps_total": total})


def _evaluate_members(
    root: Path, spec: TrainSpec, tasks: list[Any], policies: list[Any]
) -> dict[str, Any]:
    """Common-test-set evaluation plus the Fig 5 / Fig 6 data of every member."""
    ret_rows: list[dict[str, Any]] = []
    q_rows: list[dict[str, Any]] = []
    traj_rows: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}
    i_veh = spec.controlled
    for (ssdp, seed), task, pol in zip(spec.members, tasks, policies, strict=True):
        res = evaluate_task(task, pol, spec.eval_episodes, spec.eval_seed)
        run = spec.seeds.index(seed) + 1
        name = member_name(ssdp, seed)
        summary[name] = {**res.summary(), "ssdp": ssdp, "seed": seed, "run": run}
        ret_rows += [
            {"ssdp": ssdp, "seed": seed, "run": run, "episode": e, "return": repr(float(r))}
            for e, r in enumerate(res.returns)
        ]
        tr = res.trajectory
        rewards = tr.rewards[:, :, i_veh]  # (K, B)
        to_go = np.cumsum(rewards[::-1], axis=0)[::-1]
        n_q = min(10, rewards.shape[1])
        for k in range(task.params.horizon):
            obs = pol.ssdp.observe(tr.state_at(k), tr.inputs[k], i_veh)[:n_q]
            q = pol.critic_value(k, obs, tr.inputs[k, :n_q, i_veh])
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
                    "e_p": float(tr.spacing_error[k, 0, i_veh]),
                    "e_v": float(tr.speed_error[k, 0, i_veh]),
                    "acc": float(tr.acc[k, 0, i_veh]),
                    "u": float(tr.inputs[k, 0, i_veh]),
                }
            )
    write_csv(root / "eval_returns.csv", ret_rows, ["ssdp", "seed", "run", "episode", "return"])
    write_csv(root / "q_scatter.csv", q_rows, ["ssdp", "run", "episode", "k", "q", "return_to_go"])
    write_csv(
        root / "trajectory.csv", traj_rows, ["ssdp", "run", "seed", "k", "e_p", "e_v", "acc", "u"]
    )
    atomic_write_json(root / "eval.json", summary)
    return {
        name: {k: v for k, v in s.items() if k in ("mean", "std", "ssdp", "seed")}
        for name, s in summary.items()
    }


def evaluate_run_dir(
    run_dir: str | Path, episodes: int = 200, seed: int | None = None
) -> dict[str, Any]:
    """Evaluate every member of a finished run on a test set (default: the run's own)."""
    root = Path(run_dir)
    spec = _read_spec(root)
    pols = load_policies(root)
    out: dict[str, Any] = {"run_dir": str(root), "vehicle": spec.controlled, "members": {}}
    test_seed = spec.eval_seed if seed is None else seed
    for (ssdp, s), pol in pols.items():
        task = spec.task(ssdp, s)
        res = evaluate_task(task, pol, episodes, test_seed)
        out["members"][member_name(ssdp, s)] = res.summary()
    return out


def train_ddpg_run(spec_data: Mapping[str, Any], out_dir: str | Path) -> dict[str, Any]:
    """Job: the standard-DDPG baseline for every member of ``spec_data["train"]``.

    ``spec_data = {"train": TrainSpec fields, "ddpg": DDPGConfig fields}``. Writes
    ``eval_returns.csv`` (SSDP column ``DDPG (SSDP)``) on the TrainSpec's common
    test set, and ``eval.json``.
    """
    from v2xplatoon.fhddpg.ddpg import DDPGConfig, train_ddpg

    spec = TrainSpec.from_dict(spec_data["train"])
    cfg = DDPGConfig.from_dict(spec_data.get("ddpg", {}))
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_json(root / "config.json", {"version": SPEC_VERSION, "ddpg": dict(spec_data)})
    if spec.threads:
        import torch

        torch.set_num_threads(spec.threads)
    tasks = [spec.task(s, seed) for s, seed in spec.members]
    policies = train_ddpg(
        [(t, seed) for t, (_, seed) in zip(tasks, spec.members, strict=True)], cfg
    )
    rows, summary = [], {}
    for (ssdp, seed), task, pol in zip(spec.members, tasks, policies, strict=True):
        res = evaluate_task(task, pol, spec.eval_episodes, spec.eval_seed)
        label, run = f"DDPG ({ssdp})", spec.seeds.index(seed) + 1
        summary[f"{label}_seed{seed}"] = {"mean": float(res.returns.mean()), "seed": seed}
        rows += [
            {"ssdp": label, "seed": seed, "run": run, "episode": e, "return": repr(float(r))}
            for e, r in enumerate(res.returns)
        ]
    write_csv(root / "eval_returns.csv", rows, ["ssdp", "seed", "run", "episode", "return"])
    atomic_write_json(root / "eval.json", summary)
    return summary
