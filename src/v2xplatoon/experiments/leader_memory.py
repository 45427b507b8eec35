"""``v2xplatoon reproduce leader-memory``: what V2X information is worth behind a leader
whose next move can be predicted (docs/leaders.md §7).

For every ``rho`` of the preset the leader's input is Gauss-Markov,
``gauss-markov:rho=R,std=1`` (``rho = 0``: independent inputs, the paper's law). In the
two-vehicle scenario, per ``rho``:

* **learned**: FH-DDPG with the two-vehicle preset's learner (same fields, same seeds)
  and roll-out start states (:data:`TWO_VEHICLE_STARTS`) trains P1, P2 and P3 under that
  leader; model-free, it sees only observations and rewards (a swept step's leader
  inputs are those of the roll-out its leader state is copied from);
* **best linear**: each SSDP's best time-varying linear feedback on the clipped problem
  (:func:`~v2xplatoon.control.clipped_fit.fitted_linear_controller`), fitted on
  validation-seed episodes, never on the test set.

Both are scored on the same test episodes (the runs' test seed). The value of V2X
information is each SSDP's return minus P1's: for the learner paired by seed (a
t-interval across seeds), for the best linear feedback paired by episode. Files:
``leader_memory.csv`` (one row per ``rho`` and SSDP), ``leader_memory_gains.csv``,
``leader_memory.md`` and ``fig_value_vs_rho.png``, the runs under ``runs/``.

The platoon part (:func:`platoon_references`, ``platoon_reference.csv``): vehicle 4 of
the paper's platoon behind clipped-LQR(P4) predecessors, each SSDP's best linear feedback
and its gain over P4, and FH-DDPG trained there under the ``platoon_learned`` groups
(:func:`platoon_plan`). The two-vehicle SSDPs are also trained on drive-cycle segments
(:func:`segments_plan`), and so is vehicle 4 of the platoon under the
``platoon_segments`` groups (``platoon_segments.csv``). Behind the same Gauss-Markov
leaders broadcasting their next ``H`` planned inputs, the two-vehicle SSDPs are trained
with the plan (``P1+plan3``, :func:`preview_plan`; ``preview.csv``), each beside the same
SSDP without it. Table 6 behind *trained* predecessors under the ``platoon_trained``
leaders is an experiment of its own, ``reproduce leader-memory-trained``
(:mod:`~v2xplatoon.experiments.leader_memory_trained`), on these presets.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.experiments.common import collect_returns, one_torch_thread, run_all
from v2xplatoon.experiments.optimum import VEHICLE4_SSDPS
from v2xplatoon.experiments.presets import preset
from v2xplatoon.experiments.tables import markdown_table
from v2xplatoon.io import atomic_write_json, atomic_write_text, read_rows, row_columns, write_csv
from v2xplatoon.runs.backends import Job
from v2xplatoon.runs.folder import ensemble_run_name, run_dir
from v2xplatoon.runs.spec import TrainSpec, load_policies
from v2xplatoon.runs.train import train_job
from v2xplatoon.sim.leader import TEST_CYCLES, TRAIN_CYCLES
from v2xplatoon.sim.ssdp import with_preview
from v2xplatoon.stats import mean_interval, paired_difference

__all__ = [
    "PLATOON_STARTS",
    "PRESETS",
    "SEGMENTS_TEST",
    "SEGMENTS_TRAIN",
    "TWO_VEHICLE_STARTS",
    "best_linear_returns",
    "compared_cells",
    "gain_cells",
    "gain_table",
    "leader_spec_of",
    "plan",
    "preset_settings",
    "reproduce_leader_memory",
    "write_results",
]

TWO_VEHICLE_STARTS: dict[str, Any] = {
    "start_states": "rollout",
    "rollout_centre": "step",
    "rollout_others": "joint",
    "rollout_leader": "joint",
}
"""FH-DDPG fields the two-vehicle runs behind the Gauss-Markov leaders train with on top of
the learner preset: the platoon learner's roll-out start states (docs/fhddpg.md §14), not
widened. Pass 1 sweeps the preset's box for the follower, the leader's state copied from
roll-outs recorded before training; pass 2 draws the follower's start states from a box
per step around its pass-1 policy's roll-outs, the leader's state, inputs and plan from
the same roll-outs. Chosen on the validation seed (studies/leader-memory-probes): behind
``rho = 0.98`` P1, P2, P3 fall 15.4, 8.0, 4.4 % below their best linear feedback with
the preset's box and 7.5, 2.3, 1.5 % with these; twice the updates with the box alone
change nothing resolved; widening the follower's box 1.5x, or drawing the leader's
inputs fresh, costs resolved ground."""

PLATOON_STARTS: dict[str, Any] = {"rollout_widen": 1.0, "rollout_others_widen": 1.0}
"""FH-DDPG fields for vehicle 4's runs behind the Gauss-Markov leaders on top of the platoon
preset (``platoon_fhddpg``): pass 2's box and the copied states not widened (the preset
widens both 1.5x). Measured on the validation seed (studies/leader-memory-probes): behind
``rho = 0.98`` P4 and P5 fall 9.56 and 4.69 % below their best linear feedback with the
preset and 2.99 and 1.83 % with these, both resolved; behind ``rho = 0`` 0.59, 0.59 % and
0.43, 0.25 %. ``smoke`` and ``quick`` use them."""

PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "learner": "smoke",
        "learner_fhddpg": {**TWO_VEHICLE_STARTS, "rollout_episodes": 16},
        "platoon_fhddpg": PLATOON_STARTS,
        "rhos": [0.0, 0.9],
        "fit_episodes": 100,
        "platoon_ssdps": ["P4", "P5"],
        "platoon_horizon": 10,
        "platoon_learned": [{"rhos": [0.9], "ssdps": ["P4", "P5"]}],
        "segments": True,
        "platoon_segments": [["P4", "P5"]],
        "preview": {"horizon": 2, "rhos": [0.9]},
        "platoon_trained": [0.9],
    },
    "quick": {
        "learner": "quick",
        "learner_fhddpg": TWO_VEHICLE_STARTS,
        "platoon_fhddpg": PLATOON_STARTS,
        "rhos": [0.0, 0.5, 0.9, 0.98],
        "fit_episodes": 2000,
        # P6 also observes vehicle 5, which reacts to vehicle 4: the clipped fit takes
        # only exogenous columns (predecessors, the leader)
        "platoon_ssdps": [s for s in VEHICLE4_SSDPS if s != "P6"],
        "platoon_horizon": None,
        "platoon_learned": [
            {"rhos": [0.0, 0.5, 0.9, 0.98], "ssdps": ["P4", "P5"]},
            {"rhos": [0.0, 0.5, 0.9, 0.98], "ssdps": ["PF2", "PLF", "TPF", "TPLF"]},
        ],
        "segments": True,
        "platoon_segments": [["P4", "P5"], ["PF2", "PLF", "TPF", "TPLF"]],
        "preview": {"horizon": 3, "rhos": [0.0, 0.5, 0.9, 0.98]},
        "platoon_trained": [0.0, 0.5, 0.9, 0.98],
    },
}
"""``learner``: the two-vehicle preset whose FH-DDPG settings, seeds and test set are used,
with the FH-DDPG fields ``learner_fhddpg`` on top (:data:`TWO_VEHICLE_STARTS`);
``rhos``: the leader's lag-1 correlations; ``fit_episodes``: validation episodes of each
best-linear fit; ``platoon_ssdps``: vehicle 4's SSDPs in the platoon's reference table
(``platoon_horizon``: its ``K``, ``None``: the paper's; it must be the platoon preset
``learner``'s); ``platoon_learned``: groups of ``rhos`` and ``ssdps`` under which FH-DDPG
(the platoon preset ``learner``, the fields ``platoon_fhddpg`` on top: :data:`PLATOON_STARTS`)
trains vehicle 4 behind clipped-LQR(P4) predecessors, one ensemble per group and ``rho``
(the P4 baseline in one of them); ``segments``: also train the two-vehicle SSDPs on
drive-cycle segments of the training cycles and score them on the held-out ones;
``platoon_segments``: groups of vehicle 4's
SSDPs trained so too, behind clipped-LQR(P4) predecessors (one ensemble per group, the P4
baseline in one of them); ``preview``: the leader's plan ``horizon`` and the ``rhos`` behind
whose broadcasting leader the two-vehicle SSDPs train with the plan (each ``rho`` must be
in ``rhos``: the same SSDP without the plan is its run there); ``platoon_trained``: the
``rhos`` behind whose leader ``reproduce leader-memory-trained`` trains Table 6 behind
trained predecessors (:mod:`~v2xplatoon.experiments.leader_memory_trained`; ``reproduce
leader-memory`` does not train them)."""

PLATOON_BASELINE = "P4"
"""Vehicle 4's SSDP with its predecessor's information only (Table 6's reference point)."""

BASELINE = "P1"
"""The SSDP without V2X information (the two-vehicle follower's own sensors)."""


def leader_spec_of(rho: float) -> dict[str, Any]:
    """The ``[leader]`` table of ``rho``: Gauss-Markov, stationary std 1 m/s^2."""
    return {"model": "gauss-markov", "rho": float(rho), "std": 1.0}


def two_vehicle_learner(settings: Mapping[str, Any]) -> dict[str, Any]:
    """The two-vehicle preset ``settings["learner"]`` with ``settings["learner_fhddpg"]``'s
    FH-DDPG fields on top: the two-vehicle runs behind the Gauss-Markov leaders (with and
    without the plan) train with it."""
    return preset("two-vehicle", settings["learner"], settings.get("learner_fhddpg"))


def plan(out: Path, settings: Mapping[str, Any]) -> dict[float, list[Job]]:
    """``rho -> its FH-DDPG ensemble jobs`` (one per group of the learner preset)."""
    cfg = two_vehicle_learner(settings)
    jobs: dict[float, list[Job]] = {}
    for rho in settings["rhos"]:
        jobs[float(rho)] = []
        for g in cfg["groups"]:
            spec = TrainSpec.from_dict({**cfg["spec"], **g, "leader": leader_spec_of(rho)})
            name = f"rho{rho:g}_" + ensemble_run_name(spec.ssdps, spec.seeds)
            jobs[float(rho)].append(train_job(name, spec, run_dir(out, name)))
    return jobs


def _platoon_spec(
    settings: Mapping[str, Any],
    ssdps: Sequence[str],
    leader: float | Mapping[str, Any],
    overrides: Mapping[str, Any] | None = None,
) -> TrainSpec:
    """Vehicle 4's spec behind ``leader`` (a ``rho``, or a ``[leader]`` table) with the
    platoon preset ``settings["learner"]`` (and FH-DDPG ``overrides`` on top)."""
    base = preset("platoon", settings["learner"], overrides)["spec"]
    fields = {"scenario": "platoon", "vehicle": 4, "ssdps": list(ssdps)}
    table = leader if isinstance(leader, Mapping) else leader_spec_of(leader)
    return TrainSpec.from_dict({**base, **fields, "leader": dict(table)})


SEGMENTS_TRAIN = {"model": "segments", "cycles": list(TRAIN_CYCLES)}
"""The ``[leader]`` table of the segments runs: windows of the training cycles."""
SEGMENTS_TEST = {"model": "segments", "cycles": list(TEST_CYCLES)}
"""The leader they are scored behind: windows of the held-out cycles (docs/leaders.md §3)."""


def segments_plan(out: Path, settings: Mapping[str, Any]) -> list[Job]:
    """The two-vehicle ensembles trained on drive-cycle segments (empty without
    ``settings["segments"]``), with the learner preset alone (no ``learner_fhddpg``)."""
    if not settings.get("segments"):
        return []
    cfg = preset("two-vehicle", settings["learner"])  # the starts were not probed here
    jobs = []
    for g in cfg["groups"]:
        spec = TrainSpec.from_dict({**cfg["spec"], **g, "leader": SEGMENTS_TRAIN})
        name = "segments_" + ensemble_run_name(spec.ssdps, spec.seeds)
        jobs.append(train_job(name, spec, run_dir(out, name)))
    return jobs


def preview_leader(rho: float, horizon: int) -> dict[str, Any]:
    """The ``[leader]`` table of ``rho`` broadcasting its next ``horizon`` planned inputs."""
    return {**leader_spec_of(rho), "preview": int(horizon)}


def preview_plan(out: Path, settings: Mapping[str, Any]) -> dict[float, list[Job]]:
    """``rho -> the two-vehicle ensembles with the plan`` (``P1+plan3``, ...) behind the
    leader broadcasting it (empty without ``settings["preview"]``)."""
    pv = settings.get("preview")
    if not pv:
        return {}
    missing = sorted(set(map(float, pv["rhos"])) - set(map(float, settings["rhos"])))
    if missing:
        raise ValueError(f"preview.rhos: {missing} not in rhos (the runs without the plan)")
    cfg = two_vehicle_learner(settings)
    h = int(pv["horizon"])
    jobs: dict[float, list[Job]] = {}
    for rho in pv["rhos"]:
        jobs[float(rho)] = []
        for g in cfg["groups"]:
            ssdps = [with_preview(s, h).name for s in g["ssdps"]]
            leader = preview_leader(rho, h)
            spec = TrainSpec.from_dict({**cfg["spec"], **g, "ssdps": ssdps, "leader": leader})
            name = f"preview{h}_rho{rho:g}_" + ensemble_run_name(spec.ssdps, spec.seeds)
            jobs[float(rho)].append(train_job(name, spec, run_dir(out, name)))
    return jobs


def preview_rows(
    preview_jobs: Mapping[float, Sequence[Job]],
    base_jobs: Mapping[float, Sequence[Job]],
    fit_episodes: int,
) -> list[dict[str, Any]]:
    """Per ``rho`` and SSDP with the plan, on the broadcasting leader's test episodes: the
    best linear feedback and FH-DDPG, and the plan's gain over the same SSDP without it. The
    runs without the plan are re-scored behind the broadcasting leader (their SSDP ignores
    the plan); FH-DDPG's gain is paired by seed, the best linear feedback's by episode."""
    from v2xplatoon.sim.evaluation import evaluate_task
    from v2xplatoon.sim.ssdp import without_preview

    rows = []
    for rho, js in preview_jobs.items():
        test = TrainSpec.from_dict(js[0].spec)
        n, seed = test.eval_episodes, test.eval_seed
        learned = collect_returns([Path(j.out_dir) for j in js])  # ssdp+plan -> (seeds, eps)
        plain: dict[str, dict[int, float]] = {}
        for job in base_jobs[rho]:
            for (ssdp, s), policy in sorted(load_policies(Path(job.out_dir)).items()):
                res = evaluate_task(test.task(ssdp, s), policy, n, seed)
                plain.setdefault(ssdp, {})[s] = float(res.returns.mean())
        for ssdp, runs in learned.items():
            base = without_preview(ssdp).name
            means = runs.mean(axis=1)
            best = _best_linear(test, ssdp, fit_episodes)
            best_base = _best_linear(test, base, fit_episodes)
            theirs = np.array([v for _, v in sorted(plain[base].items())])
            opt, got = paired_difference(best, best_base), mean_interval(means - theirs)
            cells = compared_cells(ssdp, float(best.mean()), means)
            rows.append({"rho": rho, **cells, **gain_cells(opt, got)})
    return rows


def platoon_segments_plan(out: Path, settings: Mapping[str, Any]) -> list[Job]:
    """Vehicle 4's ensembles trained on drive-cycle segments behind clipped-LQR(P4)
    predecessors, one per group of ``settings["platoon_segments"]`` (empty without), with
    the platoon preset alone: behind segments its widened starts beat :data:`PLATOON_STARTS`
    and a 2x widening on the validation seed (studies/leader-memory-probes)."""
    jobs = []
    for ssdps in settings.get("platoon_segments") or []:
        spec = _platoon_spec(settings, ssdps, SEGMENTS_TRAIN)
        name = "platoon_segments_vehicle4_" + "-".join(spec.ssdps)
        jobs.append(train_job(name, spec, run_dir(out, name)))
    return jobs


def segments_rows(
    jobs: Sequence[Job], fit_episodes: int, baseline: str = BASELINE
) -> list[dict[str, Any]]:
    """Per SSDP, on the held-out cycles' test episodes: FH-DDPG trained on the training
    cycles (every member's policy re-scored) and the best linear feedback fitted on the
    training cycles, with the gains over ``baseline`` (FH-DDPG paired by seed, the
    reference by episode)."""
    from v2xplatoon.sim.evaluation import evaluate_task

    learned: dict[str, dict[int, float]] = {}
    ref: dict[str, np.ndarray] = {}
    for job in jobs:
        policies = load_policies(Path(job.out_dir))
        test = TrainSpec.from_dict({**job.spec, "leader": SEGMENTS_TEST})
        train = TrainSpec.from_dict(job.spec)
        for (ssdp, seed), policy in sorted(policies.items()):
            res = evaluate_task(test.task(ssdp, seed), policy, test.eval_episodes, test.eval_seed)
            learned.setdefault(ssdp, {})[seed] = float(res.returns.mean())
            if ssdp in ref:
                continue
            fit_on, score_on = train.task(ssdp, seed), test.task(ssdp, seed)
            ref[ssdp] = best_linear_returns(
                fit_on, score_on.leader, fit_episodes, test.eval_episodes, test.eval_seed
            )
    rows = []
    base = np.array([v for _, v in sorted(learned.get(baseline, {}).items())])
    for ssdp, by_seed in learned.items():
        means = np.array([v for _, v in sorted(by_seed.items())])
        row = compared_cells(ssdp, float(ref[ssdp].mean()), means)
        if ssdp != baseline and base.size == means.size:
            opt = paired_difference(ref[ssdp], ref[baseline])
            row.update(gain_cells(opt, mean_interval(means - base)))
        rows.append(row)
    return rows


def platoon_plan(out: Path, settings: Mapping[str, Any]) -> dict[float, list[Job]]:
    """``rho -> vehicle 4's FH-DDPG jobs`` behind clipped-LQR(P4) predecessors (the linear
    platoon of ``reproduce platoon``, with the platoon preset's learner and seeds and the
    FH-DDPG fields ``settings["platoon_fhddpg"]`` on top, :data:`PLATOON_STARTS`), one per
    group of ``settings["platoon_learned"]`` that names ``rho``."""
    jobs: dict[float, list[Job]] = {}
    for group in settings.get("platoon_learned") or []:
        for rho in group["rhos"]:
            spec = _platoon_spec(settings, group["ssdps"], rho, settings.get("platoon_fhddpg"))
            name = f"platoon_rho{rho:g}_vehicle4_" + "-".join(spec.ssdps)
            jobs.setdefault(float(rho), []).append(train_job(name, spec, run_dir(out, name)))
    return jobs


def preset_settings(preset_name: str) -> Mapping[str, Any]:
    """The settings of :data:`PRESETS` ``preset_name`` (a one-line error naming the choices)."""
    if preset_name not in PRESETS:
        raise ValueError(f"preset: unknown preset {preset_name!r}; available: {sorted(PRESETS)}")
    return PRESETS[preset_name]


def reproduce_leader_memory(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
) -> list[dict[str, Any]]:
    """Train every run (resuming finished ones), fit the references, write the files."""
    settings = preset_settings(preset_name)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan(out, settings)
    platoon = platoon_plan(out, settings)
    segments = segments_plan(out, settings)
    platoon_segments = platoon_segments_plan(out, settings)
    preview = preview_plan(out, settings)
    t0 = time.perf_counter()
    every = [j for js in (*platoon.values(), *jobs.values(), *preview.values()) for j in js]
    # behind the Gauss-Markov leaders first, then the drive-cycle segments
    run_all(every + segments + platoon_segments, "leader-memory FH-DDPG", backend, workers, quiet)
    timings = {"training_s": time.perf_counter() - t0}
    return write_results(out, jobs, settings, timings, platoon, segments, platoon_segments, preview)


def _best_linear(spec: TrainSpec, ssdp: str, fit_episodes: int) -> np.ndarray:
    """``(episodes,)`` test returns of ``ssdp``'s best linear feedback under ``spec``'s leader."""
    task = spec.task(ssdp, spec.seeds[0])
    return best_linear_returns(task, task.leader, fit_episodes, spec.eval_episodes, spec.eval_seed)


def best_linear_returns(
    task: Any, test_leader: Any, fit_episodes: int, episodes: int, seed: int
) -> np.ndarray:
    """``(episodes,)`` returns of the best linear feedback of ``task``'s vehicle on its SSDP,
    fitted behind ``task``'s leader and other followers (validation-seed episodes,
    :func:`~v2xplatoon.control.clipped_fit.fitted_linear_controller`), scored behind
    ``test_leader`` on ``episodes`` test episodes of ``seed``."""
    from v2xplatoon.control.clipped_fit import fitted_linear_controller
    from v2xplatoon.sim.evaluation import evaluate

    p, i = task.params, task.vehicle
    others = {j: c for j, c in task.controllers.items() if j != i}
    ctrl = fitted_linear_controller(p, i, task.ssdp, task.leader, others, episodes=fit_episodes)
    return evaluate(p, {**others, i: ctrl}, i, test_leader, episodes, seed).returns


def platoon_references(settings: Mapping[str, Any], episodes: int, seed: int) -> list[dict]:
    """Vehicle 4 of the paper's platoon behind clipped-LQR(P4) predecessors: for every
    ``rho`` and SSDP of ``settings["platoon_ssdps"]``, its best linear feedback on the
    clipped problem (fitted on validation-seed episodes) scored on ``episodes`` test
    episodes of ``seed``, and its gain over P4 paired by episode."""
    from v2xplatoon.control.lqr import default_controllers
    from v2xplatoon.sim.leader import LeaderConfig
    from v2xplatoon.sim.params import paper_platoon
    from v2xplatoon.sim.task import VehicleTask

    k = settings.get("platoon_horizon")
    p = paper_platoon() if k is None else paper_platoon(horizon=int(k))
    others = default_controllers(p, skip=4)
    rows: list[dict[str, Any]] = []
    for rho in settings["rhos"]:
        leader = LeaderConfig.from_dict(leader_spec_of(rho)).build(p)
        got = {}
        for ssdp in settings["platoon_ssdps"]:
            task = VehicleTask(p, 4, ssdp, others, leader)
            n = int(settings["fit_episodes"])
            got[ssdp] = best_linear_returns(task, leader, n, episodes, seed)
        base = got.get(PLATOON_BASELINE)
        for ssdp, returns in got.items():
            row = {"rho": float(rho), "ssdp": ssdp, "best_linear": float(returns.mean())}
            if base is not None and ssdp != PLATOON_BASELINE:
                gain = paired_difference(returns, base)
                row.update(
                    gain=gain.mean,
                    gain_low=gain.low,
                    gain_high=gain.high,
                    gain_percent=100.0 * gain.mean / abs(float(base.mean())),
                )
            rows.append(row)
    return rows


def write_results(
    out: Path,
    jobs: Mapping[float, Sequence[Job]],
    settings: Mapping[str, Any],
    timings: dict[str, float] | None = None,
    platoon_jobs: Mapping[float, Sequence[Job]] | None = None,
    segment_jobs: Sequence[Job] = (),
    platoon_segment_jobs: Sequence[Job] = (),
    preview_jobs: Mapping[float, Sequence[Job]] | None = None,
) -> list[dict[str, Any]]:
    """The tables, gains, figure and reading of the finished runs in ``jobs`` (and of
    vehicle 4's runs ``platoon_jobs``, merged into the platoon table; of the segments runs
    of both scenarios; of the plan's runs)."""
    timings = dict(timings or {})
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    gains: list[dict[str, Any]] = []
    with one_torch_thread():
        for rho, js in jobs.items():
            for j in js:
                load_policies(Path(j.out_dir))  # a clear error if a run is unfinished
            spec = TrainSpec.from_dict(js[0].spec)
            learned = collect_returns([Path(j.out_dir) for j in js])  # ssdp -> (seeds, eps)
            ref = {s: _best_linear(spec, s, int(settings["fit_episodes"])) for s in learned}
            for ssdp, runs in learned.items():
                means = runs.mean(axis=1)
                row = {
                    "rho": rho,
                    **compared_cells(ssdp, float(ref[ssdp].mean()), means),
                    "std_seeds": float(means.std(ddof=1)) if means.size > 1 else 0.0,
                }
                row.update({f"run{i + 1}": float(m) for i, m in enumerate(means)})
                rows.append(row)
                if ssdp == BASELINE or BASELINE not in learned:
                    continue
                opt = paired_difference(ref[ssdp], ref[BASELINE])
                got = mean_interval(means - learned[BASELINE].mean(axis=1))
                gains.append(
                    {
                        "rho": rho,
                        "ssdp": ssdp,
                        "best_linear_gain": opt.mean,
                        "best_linear_low": opt.low,
                        "best_linear_high": opt.high,
                        "best_linear_gain_percent": 100.0 * opt.mean / abs(ref[BASELINE].mean()),
                        "learned_gain": got.mean,
                        "learned_low": got.low,
                        "learned_high": got.high,
                        "resolved": int(got.low > 0 or got.high < 0),
                    }
                )
        t1 = time.perf_counter()
        pspec = _platoon_spec(settings, ["P4"], 0.0)  # the platoon runs' test set
        platoon = platoon_references(settings, pspec.eval_episodes, pspec.eval_seed)
        timings["platoon_references_s"] = time.perf_counter() - t1
        _merge_learned(platoon, platoon_jobs or {})
        t1 = time.perf_counter()
        fit = int(settings["fit_episodes"])
        segments = segments_rows(segment_jobs, fit) if segment_jobs else []
        timings["segments_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        psegments = (
            segments_rows(platoon_segment_jobs, fit, PLATOON_BASELINE)
            if platoon_segment_jobs
            else []
        )
        timings["platoon_segments_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        previews = preview_rows(preview_jobs, jobs, fit) if preview_jobs else []
        timings["preview_s"] = time.perf_counter() - t1
    timings["references_s"] = time.perf_counter() - t0
    pcols = ["rho", "ssdp", "best_linear", "gain", "gain_low", "gain_high", "gain_percent"]
    pcols += [c for c in LEARNED_COLUMNS if any(c in r for r in platoon)]
    write_csv(out / "platoon_reference.csv", platoon, pcols)
    columns = row_columns(rows)
    write_csv(out / "leader_memory.csv", rows, columns)
    write_csv(out / "leader_memory_gains.csv", gains, list(gains[0]) if gains else ["rho"])
    atomic_write_json(out / "timings.json", timings)
    if gains:
        fig_value_vs_rho(out / "leader_memory_gains.csv", out / "fig_value_vs_rho.png")
    tables = (
        ("segments.csv", segments),
        ("platoon_segments.csv", psegments),
        ("preview.csv", previews),
    )
    for name, seg in tables:
        if seg:
            write_csv(out / name, seg, row_columns(seg))
    text = _markdown(rows, gains, platoon, settings) + _segments_markdown(segments)
    text += _segments_markdown(psegments, PLATOON_BASELINE) + _preview_markdown(previews)
    atomic_write_text(out / "leader_memory.md", text)
    return rows


LEARNED_COLUMNS = [
    "learned",
    "learned_gap_percent",
    "learned_gain",
    "learned_gain_low",
    "learned_gain_high",
    "seeds",
]
"""Columns of ``platoon_reference.csv`` for the rows FH-DDPG trained."""


def _merge_learned(rows: list[dict[str, Any]], jobs: Mapping[float, Sequence[Job]]) -> None:
    """Add FH-DDPG's mean return, its gap to the best linear feedback and its gain over P4
    (paired by seed, 95 % t-interval) to the platoon rows of every trained ``rho``."""
    for rho, js in jobs.items():
        for job in js:
            load_policies(Path(job.out_dir))  # a clear error if a run is unfinished
        learned = collect_returns([Path(job.out_dir) for job in js])
        base = learned.get(PLATOON_BASELINE)
        for row in rows:
            if row["rho"] != rho or row["ssdp"] not in learned:
                continue
            means = learned[row["ssdp"]].mean(axis=1)
            row["learned"] = float(means.mean())
            row["learned_gap_percent"] = _gap_percent(row["best_linear"], row["learned"])
            row["seeds"] = int(means.size)
            if base is not None and row["ssdp"] != PLATOON_BASELINE:
                got = mean_interval(means - base.mean(axis=1))
                row.update(learned_gain=got.mean, learned_gain_low=got.low)
                row["learned_gain_high"] = got.high


def fig_value_vs_rho(csv_path: str | Path, out: str | Path) -> Path:
    """Each V2X SSDP's gain over P1 against ``rho``: best linear (line) and learned (markers
    with the 95 % interval across seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from v2xplatoon.experiments.plots import save_figure

    data = read_rows(csv_path)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, ssdp in enumerate(dict.fromkeys(r["ssdp"] for r in data)):
        rs = sorted((r for r in data if r["ssdp"] == ssdp), key=lambda r: float(r["rho"]))
        rho = np.array([float(r["rho"]) for r in rs])
        best = np.array([float(r["best_linear_gain"]) for r in rs])
        got = np.array([float(r["learned_gain"]) for r in rs])
        err = np.array(
            [
                [g - float(r["learned_low"]), float(r["learned_high"]) - g]
                for r, g in zip(rs, got, strict=True)
            ]
        ).T
        color = f"C{i}"
        ax.plot(rho, best, "-", color=color, label=f"{ssdp} - P1, best linear")
        ax.errorbar(
            rho, got, yerr=err, fmt="o", color=color, capsize=3, label=f"{ssdp} - P1, FH-DDPG"
        )
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("leader's lag-1 correlation rho")
    ax.set_ylabel("return gain over P1 (scaled)")
    ax.set_title("Value of V2X information against leader predictability")
    ax.legend(fontsize=8)
    return save_figure(fig, out)


def _markdown(
    rows: list[dict], gains: list[dict], platoon: list[dict], settings: Mapping[str, Any]
) -> str:
    head = ["rho", "SSDP", "best linear", "FH-DDPG", "gap to best linear", "std (seeds)"]
    cells = [[f"{r['rho']:g}", *_compared(r, "gap_percent"), f"{r['std_seeds']:.4f}"] for r in rows]
    ghead = ["rho", "gain", "best linear", "best linear [%]", "FH-DDPG (95 % across seeds)"]
    gcells = [
        [
            f"{g['rho']:g}",
            f"{g['ssdp']} - {BASELINE}",
            _interval(g, "best_linear_gain", "best_linear_low", "best_linear_high"),
            f"{g['best_linear_gain_percent']:+.2f} %",
            _interval(g, "learned_gain", "learned_low", "learned_high")
            + ("" if g["resolved"] else " (not resolved)"),
        ]
        for g in gains
    ]
    lines = [
        "# The value of V2X information behind a leader with memory (two-vehicle)",
        "",
        f"Leader `gauss-markov:rho=R,std=1` for R in {list(settings['rhos'])}; FH-DDPG with "
        f"the two-vehicle `{settings['learner']}` learner{_starts_note(settings)}, trained "
        "under each leader; best "
        "linear = each SSDP's best time-varying linear feedback on the clipped problem, "
        f"fitted on {settings['fit_episodes']} validation-seed episodes. Both on the same "
        "test episodes (the runs' test seed). Gap = how far FH-DDPG is below the best "
        "linear feedback, in % of it.",
        "",
        *markdown_table(head, cells),
        "",
        "## Value of V2X information: each SSDP minus P1",
        "",
        "Best linear: paired by test episode (95 % t-interval); FH-DDPG: paired by "
        "training seed (95 % t-interval across seeds).",
        "",
        *markdown_table(ghead, gcells),
        "",
        "![gain against rho](fig_value_vs_rho.png)",
        "",
        "## The platoon: vehicle 4 behind clipped-LQR(P4) predecessors (reference only)",
        "",
        "Each SSDP's best linear feedback on the clipped problem (fitted on validation-seed "
        "episodes, the same leaders), on the same test episodes; gain over P4 paired by "
        "episode (95 % t-interval). No learner here yet.",
        "",
        *markdown_table(
            ["rho", "SSDP", "best linear", "gain over P4", "gain [%]"],
            [
                [
                    f"{r['rho']:g}",
                    r["ssdp"],
                    f"{r['best_linear']:.4f}",
                    _interval(r, "gain", "gain_low", "gain_high", "+.2e"),
                    f"{r['gain_percent']:+.3f} %" if "gain" in r else "-",
                ]
                for r in platoon
            ],
        ),
        "",
        *_learned_platoon_table(platoon),
    ]
    return "\n".join(lines)


def _starts_note(settings: Mapping[str, Any]) -> str:
    """`` and the platoon learner's start states`` where ``learner_fhddpg`` sets them."""
    fields = settings.get("learner_fhddpg") or {}
    if fields.get("start_states") != "rollout":
        return ""
    return " and the platoon learner's roll-out start states (docs/leaders.md §7)"


def _learned_platoon_table(platoon: list[dict[str, Any]]) -> list[str]:
    rows = [r for r in platoon if "learned" in r]
    if not rows:
        return []
    head = ["rho", "SSDP", "best linear", "FH-DDPG", "gap", "FH-DDPG gain over P4"]
    cells = [
        [
            f"{r['rho']:g}",
            *_compared(r, "learned_gap_percent"),
            _interval(r, "learned_gain", "learned_gain_low", "learned_gain_high"),
        ]
        for r in rows
    ]
    return [
        "### FH-DDPG in the platoon under these leaders",
        "",
        "Vehicle 4 trained by the platoon preset's learner behind the same clipped-LQR(P4) "
        "predecessors (seeds as in `reproduce platoon`); gain over P4 paired by training "
        "seed (95 % t-interval across seeds).",
        "",
        *markdown_table(head, cells),
        "",
    ]


def _segments_markdown(rows: list[dict[str, Any]], baseline: str = BASELINE) -> str:
    if not rows:
        return ""
    head = ["SSDP", "best linear", "FH-DDPG", "gap", f"gain over {baseline}, best linear"]
    head.append("FH-DDPG")
    cells = [
        [
            *_compared(r, "gap_percent"),
            _interval(r, "best_linear_gain", "best_linear_low", "best_linear_high"),
            _interval(r, "learned_gain", "learned_low", "learned_high"),
        ]
        for r in rows
    ]
    platoon = baseline == PLATOON_BASELINE
    where = "The platoon, vehicle 4" if platoon else "Drive-cycle segments"
    who = (
        "Vehicle 4 of the paper's platoon behind clipped-LQR(P4) predecessors, FH-DDPG with "
        "the platoon preset's learner"
        if platoon
        else "The two-vehicle follower, FH-DDPG with the same learner"
    )
    lines = [
        "",
        f"## {where}: trained on UDDS and HWFET segments, scored on US06 and WLTC",
        "",
        f"Leader `segments`: windows of the drive-cycle leader inputs. {who}. FH-DDPG and "
        "the best linear feedbacks are trained or fitted on windows of the training cycles "
        "and scored on windows of the held-out ones (the runs' test seed); gains over "
        f"{baseline} paired by seed (FH-DDPG) and by episode (best linear).",
        "",
        *markdown_table(head, cells),
        "",
    ]
    return "\n".join(lines)


def _preview_markdown(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    head, cells = gain_table(rows, "plan's gain")
    lines = [
        "",
        "## The leader's plan: the two-vehicle SSDPs with the leader's next planned inputs",
        "",
        "Leader `gauss-markov:rho=R,std=1/preview:H`: it broadcasts its next H planned "
        "inputs, which `+planH` SSDPs observe. FH-DDPG (the same learner) trained under "
        "each, and the best linear feedbacks fitted, behind that leader; scored on its "
        "test episodes. The plan's gain is each SSDP with the plan minus the same SSDP "
        "without it behind the same leader (the runs above re-scored there): paired by "
        "seed (FH-DDPG) and by episode (best linear).",
        "",
        *markdown_table(head, cells),
        "",
    ]
    return "\n".join(lines)


def gain_table(
    rows: list[dict[str, Any]], gain: str, fmt: str = "+.4f", mark: bool = False
) -> tuple[list[str], list[list[str]]]:
    """Header and cells of a table of ``rows`` by ``rho`` and SSDP: best linear, FH-DDPG,
    the gap, and the ``gain`` of each (best linear's in ``fmt``; ``mark``: "not resolved"
    after FH-DDPG's interval where the row's ``resolved`` is 0)."""
    head = ["rho", "SSDP", "best linear", "FH-DDPG", "gap", f"{gain}, best linear", "FH-DDPG"]
    cells = [
        [
            f"{r['rho']:g}",
            *_compared(r, "gap_percent"),
            _interval(r, "best_linear_gain", "best_linear_low", "best_linear_high", fmt),
            _interval(r, "learned_gain", "learned_low", "learned_high")
            + (" (not resolved)" if mark and not r.get("resolved", 1) else ""),
        ]
        for r in rows
    ]
    return head, cells


def _gap_percent(best: float, learned: float) -> float:
    """How far ``learned`` is below the best linear feedback ``best``, in % of it."""
    return 100.0 * (best - learned) / abs(best)


def compared_cells(ssdp: str, best: float, means: np.ndarray) -> dict[str, Any]:
    """A table row's SSDP, best linear return, FH-DDPG's seed-averaged return of the runs'
    means ``(seeds,)``, the gap between them and the seeds."""
    learned = float(means.mean())
    return {
        "ssdp": ssdp,
        "best_linear": best,
        "learned": learned,
        "gap_percent": _gap_percent(best, learned),
        "seeds": int(means.size),
    }


def gain_cells(opt: Any, got: Any) -> dict[str, float]:
    """A gain's cells: the best linear feedback's ``opt`` and FH-DDPG's ``got`` intervals."""
    return {
        "best_linear_gain": opt.mean,
        "best_linear_low": opt.low,
        "best_linear_high": opt.high,
        "learned_gain": got.mean,
        "learned_low": got.low,
        "learned_high": got.high,
    }


def _interval(row: Mapping[str, Any], mean: str, low: str, high: str, fmt: str = "+.4f") -> str:
    """``mean [low, high]`` of ``row``'s three fields; ``-`` where the row has none."""
    if mean not in row:
        return "-"
    return f"{row[mean]:{fmt}} [{row[low]:{fmt}}, {row[high]:{fmt}}]"


def _compared(row: Mapping[str, Any], gap: str) -> list[str]:
    """The cells SSDP, best linear, FH-DDPG and the gap (field ``gap``) of a table row."""
    return [row["ssdp"], f"{row['best_linear']:.4f}", f"{row['learned']:.4f}", f"{row[gap]:.2f} %"]
