"""Training runs as folders that survive interruption; the job functions of the reproductions.

:func:`train_run` trains one FH-DDPG ensemble - every ``(ssdp, seed)`` of a
:class:`~v2xplatoon.runs.spec.TrainSpec` for one follower - into its own
folder (layout in :mod:`v2xplatoon.runs.folder`): its config, one checkpoint
per step, metrics, progress, the Fig 4 convergence data, the policies and the
evaluation on the common test set. Figure data beyond Fig 4 is extracted by
the experiments from the finished runs' policies.

Rerunning :func:`train_run` on the same folder resumes after the last finished
step and ends with the same files as an uninterrupted run (each step's
randomness is derived from ``(seed, k)``, docs/fhddpg.md §10). With
``start_states="rollout"`` (docs/fhddpg.md §14) pass 1 checkpoints to
``step_KKK.pt``, pass 2 to ``pass2_step_KKK.pt``; a resume past pass 1 records
the roll-outs again from the pass-1 checkpoints, and the exported policies are
pass 2's. A folder holding
another spec, or a corrupt checkpoint, raises ``ValueError``: never a silent
restart.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from v2xplatoon.io import read_json
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import RunFolder, member_name
from v2xplatoon.runs.spec import SPEC_VERSION, TrainSpec, load_policies, read_spec, spec_record
from v2xplatoon.sim.channel import ChannelConfig, observed_ssdp
from v2xplatoon.sim.evaluation import evaluate_task
from v2xplatoon.sim.rollout import InputFilter

__all__ = [
    "train_run",
    "run_identity",
    "config_hash",
    "CONFIG_HASH_KEY",
    "evaluate_run_dir",
    "train_ddpg_run",
    "train_job",
    "ddpg_job",
    "TRAIN_JOB",
    "DDPG_JOB",
]

TRAIN_JOB = f"{__name__}:train_run"
"""Job function name of :func:`train_run` (for :class:`~v2xplatoon.runs.backends.Job`)."""
DDPG_JOB = f"{__name__}:train_ddpg_run"
"""Job function name of :func:`train_ddpg_run`."""
CONFIG_HASH_KEY = "config_hash"
"""Checkpoint entry holding :func:`config_hash` of the run that wrote it (a string beside
the weights; checkpoints written before it existed have none)."""


def train_job(name: str, spec: TrainSpec, out_dir: str | Path) -> Job:
    """The backend job that trains ``spec`` into ``out_dir``.

    A folder that finished a job whose spec resolves to ``spec``'s settings
    (:func:`run_identity`) keeps its recorded spec, so the job's key (its hash) still
    matches the folder's ``job.json``, however literally either spec was written.
    """
    data = spec.to_dict()
    try:
        recorded = read_json(RunFolder(out_dir).job_marker).get("spec")
        if run_identity(TrainSpec.from_dict(recorded)) == run_identity(spec):
            data = recorded
    except (OSError, ValueError, TypeError, AttributeError):
        pass  # no finished job there (or not one of ours): the spec as written
    return Job(name, TRAIN_JOB, data, str(out_dir))


def ddpg_job(name: str, spec: TrainSpec, ddpg: Mapping[str, Any], out_dir: str | Path) -> Job:
    """The backend job that trains the DDPG baseline (DDPGConfig fields ``ddpg``) of ``spec``."""
    return Job(name, DDPG_JOB, {"train": spec.to_dict(), "ddpg": dict(ddpg)}, str(out_dir))


def run_identity(spec: TrainSpec) -> dict[str, Any]:
    """What a run folder's results depend on, every setting resolved (a JSON-able dict).

    The spec's fields with ``fhddpg``, ``params`` and ``channel`` replaced by the
    FHDDPGConfig, PlatoonParams and ChannelConfig they resolve to, and ``vehicle`` by the
    controlled follower: a field set explicitly to its default equals it unset, so two
    specs that train alike have one identity, however literally they were written.
    """
    identity = spec.to_dict()
    identity["vehicle"] = spec.controlled
    identity["fhddpg"] = spec.fhddpg_config().to_dict()
    identity["params"] = spec.platoon_params().to_dict()
    identity["channel"] = None if spec.channel is None else spec.channel.to_dict()
    return identity


def config_hash(spec: TrainSpec) -> str:
    """A short content hash of :func:`run_identity` (stored in every checkpoint).

    Only the settings that differ from their defaults enter it (the spec's fields from
    ``TrainSpec()``'s, the FHDDPGConfig's from ``FHDDPGConfig()``'s, the PlatoonParams'
    from the scenario's, the channel's from the perfect channel's): a field added later,
    whose default is how runs trained before, leaves the hash of earlier runs as it was.
    """
    from v2xplatoon.fhddpg.config import FHDDPGConfig
    from v2xplatoon.scenarios import scenario_params
    from v2xplatoon.sim.channel import ChannelConfig

    identity = run_identity(spec)
    channel = identity.pop("channel")
    defaults = {
        **run_identity(TrainSpec()),
        "fhddpg": FHDDPGConfig().to_dict(),
        "params": scenario_params(spec.scenario).to_dict(),
    }
    changed = _changed(identity, defaults)
    if channel is not None:  # {}: a perfect channel, still a channel
        changed["channel"] = _changed(channel, ChannelConfig().to_dict())
    blob = json.dumps(changed, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _changed(values: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` without the entries equal to ``defaults``' (nested dicts compared entry
    by entry; a missing default counts as changed)."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        default = defaults.get(key, _MISSING)
        if isinstance(value, Mapping) and isinstance(default, Mapping):
            value = _changed(value, default)
            if value:
                out[key] = value
        elif value != default:
            out[key] = value
    return out


_MISSING = object()


def _differences(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """The keys (``fhddpg.batch_size`` for nested ones) whose values differ."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}")
    return out


def _recorded_identity(record: Mapping[str, Any]) -> dict[str, Any] | None:
    """:func:`run_identity` of a ``config.json`` record's spec under this code, or ``None``
    when the record is of another version or its spec no longer parses. A record written
    before a field existed resolves to that field's default, which is how it trained."""
    if record.get("version") != SPEC_VERSION or not isinstance(record.get("spec"), Mapping):
        return None
    try:
        return run_identity(TrainSpec.from_dict(record["spec"]))
    except (ValueError, TypeError):
        return None


def _check_or_write_config(folder: RunFolder, spec: TrainSpec) -> None:
    """Write ``config.json``, or check that the folder's run resolves to ``spec``'s settings
    (:func:`run_identity`); the record of an earlier matching run is kept as it is."""
    if not folder.config.exists():
        folder.write_config(spec_record(spec))
        return
    record = folder.read_config()
    old, new = _recorded_identity(record), run_identity(spec)
    if old != new:
        diff = ["version or spec"] if old is None else _differences(old, new)
        raise ValueError(
            f"{folder.root}: holds a run with different settings (differs in {diff}); "
            "use another run folder or delete this one"
        )


def _both(hooks: list[Callable[[int, Any], None]]) -> Callable[[int, Any], None] | None:
    """One evaluation hook calling ``hooks`` in order (``None`` when there are none)."""
    if not hooks:
        return None

    def hook(episode: int, policies: Any) -> None:
        for h in hooks:
            h(episode, policies)

    return hook


class _StepCurves:
    """Learning curves of ``spec.curve_steps`` (``step_curves.csv``, docs/fhddpg.md §11).

    The evaluation states of step ``k``: where clipped LQR (P3 information in the
    two-vehicle case, P4 in a platoon) drives each member's vehicle on the
    ``convergence_episodes`` episodes of seed ``eval_seed + 1`` (Fig 4's), behind the
    member's own other vehicles. LQR only picks the states and gives the scale: the
    learner never sees it.
    """

    def __init__(self, spec: TrainSpec, members: Any, tasks: Any, folder: RunFolder) -> None:
        self.spec, self.members, self.tasks = spec, members, tasks
        self.rows: list[dict[str, Any]] = []
        if spec.curve_steps and folder.step_curves.exists():  # a resumed run keeps its curves
            from v2xplatoon.io import read_rows

            self.rows = read_rows(folder.step_curves)
        self._runs: dict[int, tuple[Any, Any, Any]] = {}  # seed -> LQR's recorded run
        self._starts: dict[tuple[int, int], tuple[Any, Any, float]] = {}

    def keep_finished(self, trained: Any) -> None:
        """Drop the rows of steps that will train (again) in this pass."""
        done = set(trained)
        self.rows = [r for r in self.rows if int(r["step"]) in done]

    def _start(self, i: int, k: int) -> tuple[Any, Any, float]:
        """``(leader inputs, platoon state at step k, LQR's mean return-to-go)`` of member i:
        the same for every member of one seed (its other vehicles are the seed's), so one
        LQR roll-out per seed serves every step."""
        from v2xplatoon.sim.evaluation import return_to_go

        seed = int(self.members[i][1])
        if (seed, k) not in self._starts:
            if seed not in self._runs:
                from v2xplatoon.control.lqr import lqr_controller
                from v2xplatoon.sim.evaluation import test_leader_inputs
                from v2xplatoon.sim.rollout import rollout

                task, spec = self.tasks[i], self.spec
                p = task.params
                ref = "P3" if p.n_vehicles == 2 else "P4"
                ctrls = {**task.controllers, task.vehicle: lqr_controller(p, task.vehicle, ref)}
                inputs = test_leader_inputs(
                    task.leader, spec.convergence_episodes, p.horizon, spec.eval_seed + 1
                )
                traj = rollout(p, ctrls, inputs, preview=task.preview)
                self._runs[seed] = (inputs, ctrls, traj)
            inputs, ctrls, traj = self._runs[seed]
            task = self.tasks[i]
            state = traj.state_at(k)
            rtg = return_to_go(task.params, ctrls, task.vehicle, inputs, k, state, task.preview)
            lqr = float(rtg.mean())
            self._starts[seed, k] = (inputs, state, lqr)
        return self._starts[seed, k]

    def hook(self, k: int) -> Callable[[int, Any], None]:
        """The evaluation hook of step ``k``."""
        from v2xplatoon.sim.evaluation import return_to_go

        def hook(episode: int, policies: Any) -> None:
            for i, ((ssdp, seed), pol) in enumerate(zip(self.members, policies, strict=True)):
                inputs, state, lqr = self._start(i, k)
                task = self.tasks[i]
                ctrls = {**task.controllers, task.vehicle: pol}
                perf = return_to_go(
                    task.params, ctrls, task.vehicle, inputs, k, state, task.preview
                )
                self.rows.append(
                    {
                        "ssdp": ssdp,
                        "run": self.spec.run_index(seed),
                        "seed": seed,
                        "step": k,
                        "episode": episode,
                        "performance": float(perf.mean()),
                        "lqr": lqr,
                    }
                )

        return hook


def train_run(
    spec_data: Mapping[str, Any] | TrainSpec,
    out_dir: str | Path,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Train (or resume) the run in ``out_dir`` and evaluate it; the job function.

    ``progress(steps_done, steps_total)`` is called after every finished step.
    Returns per-member summaries ``{member: {mean, std, ssdp, seed}}``.
    """

    from v2xplatoon.fhddpg.trainer import FHDDPGTrainer

    spec = spec_data if isinstance(spec_data, TrainSpec) else TrainSpec.from_dict(spec_data)
    folder = RunFolder(out_dir)
    folder.root.mkdir(parents=True, exist_ok=True)
    _check_or_write_config(folder, spec)
    digest = config_hash(spec)
    _set_threads(spec)
    members = spec.members
    tasks = [spec.task(s, seed) for s, seed in members]
    trainer = FHDDPGTrainer(
        [(t, seed) for t, (_, seed) in zip(tasks, members, strict=True)], spec.fhddpg_config()
    )
    two_pass = trainer.passes == 2
    adaptive = trainer.config.budget == "adaptive"
    _load_checkpoints(trainer, folder, digest, second_pass=False)
    if two_pass and not trainer.pending_steps:
        trainer.begin_second_pass()
        _load_checkpoints(trainer, folder, digest, second_pass=True)
    metrics = [m for m in folder.read_metrics() if _kept(m, trainer)]
    total = trainer.steps_total
    conv_rows: list[dict[str, Any]] = []

    def convergence_hook(episode: int, policies: Any) -> None:  # Fig 4, while step 0 trains
        for i, ((ssdp, seed), pol) in enumerate(zip(members, policies, strict=True)):
            res = evaluate_task(tasks[i], pol, spec.convergence_episodes, spec.eval_seed + 1)
            perf = float(res.returns.mean())
            conv_rows.append(
                {
                    "ssdp": ssdp,
                    "run": spec.run_index(seed),
                    "seed": seed,
                    "episode": episode,
                    "performance": perf,
                }
            )

    curves = _StepCurves(spec, members, tasks, folder)

    folder.write_progress(trainer.steps_done, total)
    while True:
        last_pass = trainer.second_pass or not two_pass  # Fig 4 follows the exported policies
        if last_pass:
            curves.keep_finished(trainer.trained_steps)
        for k in trainer.pending_steps:
            hooks = [convergence_hook] if k == 0 and last_pass else []
            if last_pass and k in spec.curve_steps:
                hooks.append(curves.hook(k))
            hook = _both(hooks)
            step = trainer.train_step(k, eval_hook=hook)
            state = {**trainer.get_step_state(k), CONFIG_HASH_KEY: digest}
            folder.save_checkpoint(k, state, trainer.second_pass)
            for row in step.rows():
                i = int(row["member"])
                extra = {"pass": 2 if trainer.second_pass else 1} if two_pass else {}
                metrics.append({**row, "ssdp": members[i][0], "seed": members[i][1], **extra})
            folder.write_metrics(metrics, two_pass, adaptive)
            if k == 0 and last_pass:
                folder.write_convergence(conv_rows)
            if last_pass and k in spec.curve_steps:
                folder.write_step_curves(curves.rows)
            folder.write_progress(trainer.steps_done, total)
            if progress is not None:
                progress(trainer.steps_done, total)
        if last_pass:
            break
        trainer.begin_second_pass()
    policies = trainer.policies()
    for (ssdp, seed), pol in zip(members, policies, strict=True):
        pol.save(folder.policy(ssdp, seed))
    return _evaluate_members(folder, spec, tasks, policies, _updates(metrics) if adaptive else None)


def _updates(metrics: list[dict[str, Any]]) -> dict[tuple[str, int], int]:
    """``(ssdp, seed) ->`` the updates the member used over every step and pass."""
    out: dict[tuple[str, int], int] = {}
    for row in metrics:
        key = (str(row["ssdp"]), int(row["seed"]))
        out[key] = out.get(key, 0) + int(row["updates"])
    return out


def _set_threads(spec: TrainSpec) -> None:
    """Apply the spec's torch thread count (0: leave the process default)."""
    if spec.threads:
        import torch

        torch.set_num_threads(spec.threads)


def _load_checkpoints(trainer: Any, folder: RunFolder, digest: str, second_pass: bool) -> None:
    """Install the consecutive checkpoints of one pass from ``K-2`` down.

    A checkpoint that records another :func:`config_hash` than ``digest`` is refused; one
    without (written before the hash existed) is trusted to ``config.json``'s check.
    """
    for k in range(trainer.horizon - 2, -1, -1):
        path = folder.checkpoint(k, second_pass)
        if not path.exists():
            break  # backward induction: later checkpoints are useless without this one
        state = folder.load_checkpoint(k, second_pass)
        written = state.pop(CONFIG_HASH_KEY, None)
        if written is not None and written != digest:
            raise ValueError(
                f"checkpoint {path}: written by a run with other settings (config hash "
                f"{written}, this run's {digest}); delete it to retrain that step"
            )
        trainer.set_step_state(k, state)


def _kept(row: Mapping[str, Any], trainer: Any) -> bool:
    """Whether a ``metrics.csv`` row belongs to a step the resumed trainer has."""
    row_pass = int(row.get("pass") or 1)
    if trainer.second_pass and row_pass == 1:
        return True  # pass 1 is complete once pass 2 has begun
    current = 2 if trainer.second_pass else 1
    return row_pass == current and int(row["k"]) in trainer.trained_steps


def _evaluate_members(
    folder: RunFolder,
    spec: TrainSpec,
    tasks: list[Any],
    policies: list[Any],
    updates: Mapping[tuple[str, int], int] | None = None,
) -> dict[str, Any]:
    """Every member on the common test set: ``eval_returns.csv`` and ``eval.json`` (with
    ``updates``, each member's total updates: ``budget="adaptive"``)."""
    returns = []
    summary: dict[str, Any] = {}
    for (ssdp, seed), task, pol in zip(spec.members, tasks, policies, strict=True):
        res = evaluate_task(task, pol, spec.eval_episodes, spec.eval_seed)
        run = spec.run_index(seed)
        summary[member_name(ssdp, seed)] = {**res.summary(), "ssdp": ssdp, "seed": seed, "run": run}
        if updates is not None:
            summary[member_name(ssdp, seed)]["updates"] = updates[(ssdp, seed)]
        returns.append((ssdp, seed, run, res.returns))
    folder.write_eval_returns(returns)
    folder.write_eval_summary(summary)
    return {
        name: {k: v for k, v in s.items() if k in ("mean", "std", "ssdp", "seed")}
        for name, s in summary.items()
    }


def evaluate_run_dir(
    run_dir: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    channel: ChannelConfig | None = None,
    fallback: Any = None,
    safety: InputFilter | None = None,
) -> dict[str, Any]:
    """Evaluate every member of a finished run on a test set (default: the run's own,
    ``eval_episodes`` episodes of ``eval_seed``); ``safety`` filters every follower's input
    (docs/safety.md).

    ``channel`` replaces the run's own channel; every member must observe under it the
    SSDP it was trained on (:func:`~v2xplatoon.sim.channel.observed_ssdp`: the same age
    feature). ``fallback`` (a :class:`~v2xplatoon.control.fallback.FallbackConfig`) wraps
    every member reading V2X fields: on board it acts with the run's P1 member of its seed
    when there is one (``onboard`` ``auto`` or ``p1``), else with ACC; its summary gets a
    ``fallback`` entry.
    """
    spec = read_spec(run_dir)
    out: dict[str, Any] = {"run_dir": str(Path(run_dir)), "vehicle": spec.controlled, "members": {}}
    test_seed = spec.eval_seed if seed is None else seed
    episodes = spec.eval_episodes if episodes is None else episodes
    policies = load_policies(run_dir)
    if channel is not None:
        changed = {
            spec.member_ssdp(s): observed_ssdp(s, channel).name
            for s in spec.ssdps
            if observed_ssdp(s, channel).name != spec.member_ssdp(s)
        }
        if changed:
            raise ValueError(
                f"channel: policies trained on {list(changed)} would observe "
                f"{list(changed.values())}; its age feature (age, age_max) must match the run's"
            )
        spec = spec.with_channel(channel)
    from v2xplatoon.control.fallback import reads_v2x

    for (ssdp, s), pol in policies.items():
        task = spec.task(ssdp, s)
        ctrl, onboard = pol, None
        if fallback is not None and reads_v2x(task.ssdp, task.vehicle, task.params.n_vehicles):
            ctrl, onboard = member_fallback(policies, (ssdp, s), task, fallback)
        res = evaluate_task(task, ctrl, episodes, test_seed, safety)
        out["members"][member_name(ssdp, s)] = res.summary()
        if onboard is not None:
            out["members"][member_name(ssdp, s)]["fallback"] = {
                **fallback.to_dict(),
                "onboard_law": onboard,
                **ctrl.stats(),
            }
    return out


def member_fallback(
    policies: Mapping[tuple[str, int], Any], member: tuple[str, int], task: Any, config: Any
) -> tuple[Any, str]:
    """``(member's policy wrapped in a FallbackController, name of its on-board law)``: the
    P1 member of its seed (``onboard`` ``auto`` or ``p1``; ``p1`` without one is an error),
    else ACC."""
    from v2xplatoon.control.fallback import acc_controller, with_fallback

    p1 = policies.get(("P1", member[1]))
    if config.onboard == "p1" and p1 is None:
        raise ValueError(
            f"fallback.onboard: p1 needs a P1 member of seed {member[1]} in the run; "
            "use onboard=acc"
        )
    if p1 is not None and config.onboard != "acc":
        return with_fallback(policies[member], p1, config, task), f"FH-DDPG (P1) seed {member[1]}"
    return with_fallback(
        policies[member], acc_controller(task.params, task.vehicle), config, task
    ), "acc"


def train_ddpg_run(spec_data: Mapping[str, Any], out_dir: str | Path) -> dict[str, Any]:
    """Job: the standard-DDPG baseline for every member of ``spec_data["train"]``.

    ``spec_data = {"train": TrainSpec fields, "ddpg": DDPGConfig fields}``. Writes
    ``eval_returns.csv`` (SSDP column ``DDPG (SSDP)``) on the TrainSpec's common
    test set, and ``eval.json``.
    """
    from v2xplatoon.fhddpg.ddpg import DDPGConfig, train_ddpg

    spec = TrainSpec.from_dict(spec_data["train"])
    cfg = DDPGConfig.from_dict(spec_data.get("ddpg", {}))
    folder = RunFolder(out_dir)
    folder.root.mkdir(parents=True, exist_ok=True)
    folder.write_config({"version": SPEC_VERSION, "ddpg": dict(spec_data)})
    _set_threads(spec)
    tasks = [spec.task(s, seed) for s, seed in spec.members]
    policies = train_ddpg(
        [(t, seed) for t, (_, seed) in zip(tasks, spec.members, strict=True)], cfg
    )
    returns, summary = [], {}
    for (ssdp, seed), task, pol in zip(spec.members, tasks, policies, strict=True):
        res = evaluate_task(task, pol, spec.eval_episodes, spec.eval_seed)
        label = f"DDPG ({ssdp})"
        summary[member_name(label, seed)] = {"mean": float(res.returns.mean()), "seed": seed}
        returns.append((label, seed, spec.run_index(seed), res.returns))
    folder.write_eval_returns(returns)
    folder.write_eval_summary(summary)
    return summary
