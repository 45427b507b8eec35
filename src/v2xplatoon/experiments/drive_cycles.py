"""``v2xplatoon reproduce drive-cycles``: the whole platoon on drive cycles and manoeuvres.

Every profile of :data:`~v2xplatoon.sim.profiles.PROFILE_NAMES` is driven by the leader
(docs/driving.md §2) while all five followers run one kind of controller:

* ``FH-DDPG``: the P4 policies of vehicles 1..5 from a ``reproduce platoon`` results
  folder (``platoon_dir``) or trained here with the platoon preset's first five chain runs
  (:func:`~v2xplatoon.experiments.platoon.plan`), each deployed beyond its horizon as
  :class:`~v2xplatoon.control.deploy.RecedingActor` with the ``k*`` chosen on long
  Gaussian-leader episodes (:func:`~v2xplatoon.control.deploy.select_k_star`); one
  platoon per training seed;
* ``DDPG``: the stationary baseline, one agent per follower (P4, the other followers on
  clipped LQR(P4) while it trains), the two-vehicle preset's DDPG settings;
* ``LQR`` (stationary gains), ``MPC`` (receding, H = 20), ``CACC`` (Ploeg et al. gains).

Files: ``drive_cycles.csv`` (one row per profile, controller, seed and follower),
``drive_cycles.md`` (summary table and reading), ``drive_cycles_summary.csv``,
``leader_profiles.csv``, ``k_selection.csv``, ``series_<profile>.csv`` and
``fig_<profile>.png`` for WLTC and the braking manoeuvre, ``timings.json``.

This module plans and computes (:func:`choose_k_star`, :func:`drive_profiles`,
:func:`summarise` return rows) and writes the files; their text - the series rows, the
tables, the reading - is :mod:`v2xplatoon.experiments.drive_cycles_render`'s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.deploy import RecedingActor, platoon_controllers, select_k_star
from v2xplatoon.experiments.common import one_torch_thread, run_all
from v2xplatoon.experiments.drive_cycles_render import (
    CONTROLLER_ORDER,
    SERIES_COLUMNS,
    SUMMARY_HEADER,
    csv_float,
    drive_cycles_markdown,
    fig_drive_series,
    series_rows,
    summary_csv_row,
)
from v2xplatoon.experiments.platoon import FOLLOWERS, plan
from v2xplatoon.experiments.presets import QUICK_DDPG, preset
from v2xplatoon.io import atomic_write_json, atomic_write_text, read_json, read_rows, write_csv
from v2xplatoon.runs.folder import run_dir, vehicle_run_name
from v2xplatoon.runs.spec import TrainSpec, policy_for_seed, read_spec
from v2xplatoon.sim.leader import LeaderConfig, LeaderModel, make_leader
from v2xplatoon.sim.metrics import (
    FOLLOWER_METRICS,
    diverged,
    driving_metrics,
    per_vehicle_rows,
)
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.profiles import (
    PROFILE_NAMES,
    PROFILE_STANDSTILL,
    SpeedProfile,
    derive_leader_inputs,
    get_profile,
    profile_params,
)
from v2xplatoon.sim.rollout import Controller, InputFilter, rollout

__all__ = [
    "DRIVE_PRESETS",
    "CONTROLLER_ORDER",
    "FIGURE_PROFILES",
    "reproduce_drive_cycles",
    "train_platoon",
    "trained_policies",
    "truncate_profile",
    "relative_to",
    "choose_k_star",
    "drive_profiles",
    "summarise",
    "write_markdown",
]

FIGURE_PROFILES = ("wltc3b", "brake")

DRIVE_PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "profile_seconds": 60.0,
        "k_candidates": None,
        "k_episodes": 5,
        "k_horizon": 200,
        "ddpg": preset("two-vehicle", "smoke")["ddpg"]["config"],
    },
    "quick": {
        "profile_seconds": None,
        "k_candidates": [0, 10, 25, 50, 75, 90],
        "k_episodes": 20,
        "k_horizon": 600,
        "ddpg": QUICK_DDPG,
    },
}
"""Settings of the drive-cycle stage itself (the FH-DDPG training settings are the
platoon preset's): ``profile_seconds`` truncates every profile (``None``: whole),
``k_candidates`` the actor indices tried for ``k*`` (``None``: 0, K/2, K-2),
``k_episodes`` x ``k_horizon`` the Gaussian-leader selection episodes, ``ddpg`` the
DDPG baseline's :class:`~v2xplatoon.fhddpg.ddpg.DDPGConfig` fields (``quick``: 495 episodes,
as the published drive-cycle runs trained, not the two-vehicle baseline's 248)."""

ROW_COLUMNS = ("profile", "controller", "seed", "vehicle", *FOLLOWER_METRICS)


def train_platoon(
    out: Path,
    preset_name: str,
    backend: str,
    workers: int | None,
    quiet: bool,
    leader: LeaderConfig | None = None,
) -> Path:
    """Train vehicles 1..5 on P4 with the platoon preset (chain runs 1-5 of reproduce
    platoon), behind ``leader`` (``None``: the preset's Gaussian leader)."""
    cfg = preset("platoon", preset_name)
    root = out / "platoon"
    spec = cfg["spec"] if leader is None else {**cfg["spec"], "leader": leader.to_dict()}
    chain = plan(root, spec).chain
    run_all(chain, "platoon FH-DDPG (vehicles 1-5, P4)", backend, workers, quiet)
    return root


def platoon_policies(
    out: Path,
    platoon_dir: str | Path | None,
    preset_name: str,
    backend: str,
    workers: int | None,
    quiet: bool,
    timings: dict[str, float],
    leader: LeaderConfig | None = None,
) -> tuple[TrainSpec, dict[int, dict[int, Any]], Path]:
    """:func:`trained_policies` of ``platoon_dir``, or of the chain :func:`train_platoon`
    trains in ``out`` behind ``leader`` when it is ``None`` (its wall time in
    ``timings["train_fhddpg_s"]``); and the folder they were read from."""
    if platoon_dir is None:
        start = time.perf_counter()
        platoon_dir = train_platoon(out, preset_name, backend, workers, quiet, leader)
        timings["train_fhddpg_s"] = time.perf_counter() - start
    return (*trained_policies(Path(platoon_dir)), Path(platoon_dir))


def trained_policies(platoon_dir: Path) -> tuple[TrainSpec, dict[int, dict[int, Any]]]:
    """``(spec of vehicle 1's run, seed -> vehicle -> FHDDPGPolicy)`` from a platoon folder."""
    folders = {j: run_dir(platoon_dir, vehicle_run_name(j)) for j in FOLLOWERS}
    for j, folder in folders.items():
        if not folder.exists():
            raise ValueError(
                f"platoon_dir: {platoon_dir} has no run {folder.name} (vehicle {j}); pass the "
                "results folder of `v2xplatoon reproduce platoon`"
            )
    spec = read_spec(folders[1])
    seeds = [s for s in spec.seeds if all(s in read_spec(f).seeds for f in folders.values())]
    if not seeds:
        raise ValueError(f"platoon_dir: no training seed common to vehicles 1-5 in {platoon_dir}")
    return spec, {s: {j: policy_for_seed(folders[j], s, j) for j in FOLLOWERS} for s in seeds}


def _ddpg_policies(
    out: Path, params: PlatoonParams, leader_std: float, ddpg: Mapping[str, Any]
) -> dict[int, Any]:
    """One stationary DDPG agent per follower (seed 0), cached in ``out/ddpg/``."""
    import torch

    from v2xplatoon.fhddpg.ddpg import DDPGConfig, DDPGPolicy, train_ddpg
    from v2xplatoon.scenarios import make_task

    folder = out / "ddpg"
    files = {j: folder / f"vehicle{j}_P4_seed0.pt" for j in FOLLOWERS}
    config = DDPGConfig.from_dict(ddpg)
    if not all(f.exists() for f in files.values()):
        tasks = [
            make_task("platoon", ssdp="P4", vehicle=j, params=params, leader_std=leader_std)
            for j in FOLLOWERS
        ]
        trained = train_ddpg([(t, 0) for t in tasks], config)
        folder.mkdir(parents=True, exist_ok=True)
        for j, pol in zip(FOLLOWERS, trained, strict=True):
            blob = {"config": config.to_dict(), "actor": pol.actor, "critic": pol.critic}
            tmp = files[j].with_suffix(".tmp")
            torch.save(blob, tmp)
            tmp.replace(files[j])
    out_pol = {}
    for j, f in files.items():
        blob = torch.load(f, map_location="cpu", weights_only=True)
        if blob.get("config") != config.to_dict():
            raise ValueError(f"{f}: trained with other DDPG settings; delete {folder} to retrain")
        out_pol[j] = DDPGPolicy("P4", blob["actor"], blob["critic"], (params.u_min, params.u_max))
    return out_pol


GAUSSIAN_COLUMNS = ("controller", "seed", "return_per_10s", "collided_episodes", "min_gap")


def _gaussian_rows(
    spec: TrainSpec, fh: Mapping[int, Mapping[int, Any]], ddpg: Mapping[int, Any]
) -> list[dict[str, Any]]:
    """The whole platoon on the training distribution: the run's own test set (Gaussian
    leader, ``K`` of the preset, the paper's start), FH-DDPG with its time-indexed actors,
    LQR with its finite-horizon gains (docs/model.md §12)."""
    from v2xplatoon.control.lqr import default_controllers
    from v2xplatoon.sim.evaluation import test_leader_inputs

    p = spec.platoon_params()
    inputs = test_leader_inputs(
        make_leader(p, spec.leader_std), spec.eval_episodes, p.horizon, spec.eval_seed
    )
    runs: list[tuple[str, int | str, Mapping[int, Controller]]] = [
        ("FH-DDPG", s, pols) for s, pols in fh.items()
    ]
    runs += [
        ("DDPG", 0, ddpg),
        ("LQR", "-", default_controllers(p)),
        ("MPC", "-", platoon_controllers("mpc", p, context={"mpc_horizon": 20})),
        ("CACC", "-", platoon_controllers("cacc", p)),
    ]
    rows = []
    for name, seed, ctrls in runs:
        traj = rollout(p, ctrls, inputs)
        ret = traj.rewards[:, :, 1:].sum(axis=(0, 2)).mean() * 100.0 / p.horizon
        rows.append(
            {
                "controller": name,
                "seed": seed,
                "return_per_10s": float(ret),
                "collided_episodes": int(traj.collided.any(axis=1).sum()),
                "min_gap": float(traj.min_gap.min()),
            }
        )
    return rows


def truncate_profile(profile: SpeedProfile, seconds: float | None) -> SpeedProfile:
    """``profile`` cut to its first ``seconds`` [s] (``None``, or a shorter profile: whole)."""
    if seconds is None or profile.duration <= seconds:
        return profile
    keep = profile.time <= seconds
    return SpeedProfile(profile.name, profile.time[keep], profile.speed[keep], profile.source)


def choose_k_star(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    leader: LeaderModel,
    horizon: int,
    settings: Mapping[str, Any],
) -> tuple[int, dict[int, float], list[dict[str, Any]]]:
    """The deployed actor index ``k*``: the candidate of ``settings`` whose platoon return on
    long episodes behind ``leader`` (the policies' training leader,
    :meth:`~v2xplatoon.runs.spec.TrainSpec.leader_model`), averaged over the FH-DDPG seeds
    of ``fh`` (seed -> vehicle -> policy of ``horizon`` actors), is best. Returns ``(k*,
    mean return per 10 s by k, the k_selection.csv rows)``."""
    cands = settings["k_candidates"] or sorted({0, (horizon - 1) // 2, horizon - 2})
    cands = [k for k in cands if 0 <= k <= horizon - 2]
    sel_rows: list[dict[str, Any]] = []
    for seed, pols in fh.items():
        _, k_rows = select_k_star(
            base, pols, leader, cands, settings["k_episodes"], settings["k_horizon"], seed=7
        )
        sel_rows += [{"seed": seed, **r} for r in k_rows]
    mean_by_k = {
        k: float(np.mean([r["platoon_return_per_10s"] for r in sel_rows if r["k"] == k]))
        for k in cands
    }
    return max(cands, key=lambda k: mean_by_k[k]), mean_by_k, sel_rows


def drive_profiles(
    base: PlatoonParams,
    fh: Mapping[int, Mapping[int, Any]],
    ddpg: Mapping[int, Any],
    k_star: int,
    profiles: Sequence[str],
    seconds: float | None,
    safety: InputFilter | None = None,
    standstill_mode: str = PROFILE_STANDSTILL,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """Drive every profile (cut to ``seconds``) with every controller, one episode each,
    under ``standstill_mode`` (docs/model.md §5); with ``safety`` every controller drives
    once more through the filter (rows ``NAME+CBF``, docs/safety.md).

    Returns ``(drive_cycles.csv rows (ROW_COLUMNS), leader_profiles.csv rows, profile ->
    series_<profile>.csv rows)``; the series cover :data:`FIGURE_PROFILES` with the first
    FH-DDPG seed and every reference.
    """
    rows: list[dict[str, Any]] = []
    lead_rows: list[dict[str, Any]] = []
    series_by: dict[str, list[dict[str, Any]]] = {}
    for name in profiles:
        prof = truncate_profile(get_profile(name), seconds)
        drive = derive_leader_inputs(prof, base)
        p = profile_params(base, drive, standstill_mode=standstill_mode)
        lead_rows.append({"profile": prof.name, "steps": drive.horizon, **drive.tracking()})
        inputs = drive.inputs[None, :]
        runs: list[tuple[str, int | str, Mapping[int, Controller]]] = [
            ("FH-DDPG", s, {j: RecedingActor(pol, k_star) for j, pol in pols.items()})
            for s, pols in fh.items()
        ]
        runs += [
            ("DDPG", 0, ddpg),
            ("LQR", "-", platoon_controllers("lqr", p)),
            ("MPC", "-", platoon_controllers("mpc", p, context={"mpc_horizon": 20})),
            ("CACC", "-", platoon_controllers("cacc", p)),
        ]
        series: list[dict[str, Any]] = []
        for ctrl_name, run_seed, ctrls in runs:
            traj = rollout(p, ctrls, inputs)
            rows += per_vehicle_rows(
                driving_metrics(traj, p), profile=prof.name, controller=ctrl_name, seed=run_seed
            )
            if safety is not None:
                safe = rollout(p, ctrls, inputs, safety=safety)
                rows += per_vehicle_rows(
                    driving_metrics(safe, p),
                    profile=prof.name,
                    controller=f"{ctrl_name}+CBF",
                    seed=run_seed,
                )
            if name in FIGURE_PROFILES and (ctrl_name != "FH-DDPG" or run_seed == min(fh)):
                stride = 1 if drive.horizon <= 2000 else 10
                series += series_rows(traj, p, ctrl_name, stride)
        if series:
            series_by[prof.name] = series
    return rows, lead_rows, series_by


def reproduce_drive_cycles(
    out_dir: str | Path,
    preset_name: str = "quick",
    platoon_dir: str | Path | None = None,
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    profiles: Sequence[str] = PROFILE_NAMES,
    safety: InputFilter | None = None,
    standstill_mode: str = PROFILE_STANDSTILL,
    leader: LeaderConfig | None = None,
) -> dict[str, Any]:
    """Run the experiment (module docstring); returns the summary rows and timings.

    ``leader``: the leader model the platoon's FH-DDPG trains under when it is trained
    here (``None``: the preset's Gaussian leader); with ``platoon_dir`` the runs' own
    leader is used. ``k*`` is chosen on episodes behind the policies' training leader.

    ``standstill_mode`` of the profiles' episodes (default ``"hold"``; the Gaussian-leader
    rows keep the paper's model); ``safety``: :func:`drive_profiles`.

    ``platoon_dir``: an existing ``reproduce platoon`` results folder; without it the
    five P4 stages are trained in ``out_dir/platoon`` with the platoon preset
    ``preset_name`` (resumable).
    """
    if preset_name not in DRIVE_PRESETS:
        raise ValueError(f"preset: unknown {preset_name!r}; available: {sorted(DRIVE_PRESETS)}")
    settings = DRIVE_PRESETS[preset_name]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    if leader is not None and platoon_dir is not None:
        raise ValueError("leader: not with platoon_dir (its runs' own leader is used)")
    spec, fh, platoon_dir = platoon_policies(
        out, platoon_dir, preset_name, backend, workers, quiet, timings, leader
    )
    base = spec.platoon_params()
    t0 = time.perf_counter()
    ddpg = _ddpg_policies(out, base, spec.leader_std, settings["ddpg"])
    timings["train_ddpg_s"] = time.perf_counter() - t0

    with one_torch_thread():  # evaluation only: small forwards (experiments.common)
        # k*: long episodes behind the training leader from the paper's initial state
        # (not the test profiles)
        t0 = time.perf_counter()
        horizon = next(iter(next(iter(fh.values())).values())).horizon
        k_star, mean_by_k, sel_rows = choose_k_star(
            base, fh, spec.leader_model(base), horizon, settings
        )
        write_csv(
            out / "k_selection.csv", sel_rows, ["seed", "k", "platoon_return_per_10s", "min_gap"]
        )
        timings["select_k_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_csv(out / "gaussian.csv", _gaussian_rows(spec, fh, ddpg), GAUSSIAN_COLUMNS)
        timings["gaussian_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        driven = drive_profiles(
            base, fh, ddpg, k_star, profiles, settings["profile_seconds"], safety, standstill_mode
        )
        rows, lead_rows, series = driven
        for name, series_of in series.items():
            write_csv(out / f"series_{name}.csv", series_of, SERIES_COLUMNS)
        timings["evaluate_s"] = time.perf_counter() - t0
        write_csv(out / "drive_cycles.csv", rows, ROW_COLUMNS)
        lead_cols = ["profile", "steps"] + [
            c for c in lead_rows[0] if c not in ("profile", "steps")
        ]
        write_csv(out / "leader_profiles.csv", lead_rows, lead_cols)
        timings["total_s"] = time.perf_counter() - start
        atomic_write_json(out / "timings.json", timings)

        for name in FIGURE_PROFILES:
            if (out / f"series_{name}.csv").exists():
                fig_drive_series(out / f"series_{name}.csv", out / f"fig_{name}.png", name)
        # what actor k* commands in formation (zero errors, zero accelerations, zero inputs)
        equilibrium = max(
            float(np.abs(pol.act(np.zeros((1, pol.obs_dim)), k_star)).max())
            for pols in fh.values()
            for pol in pols.values()
        )
        context = {
            "equilibrium_input_max": equilibrium,
            "preset": preset_name,
            "platoon_dir": relative_to(platoon_dir, out),
            "seeds": list(fh),
            "k_star": k_star,
            "k_mean": mean_by_k,
            "horizon": horizon,
            "k_episodes": settings["k_episodes"],
            "k_horizon": settings["k_horizon"],
            "profile_seconds": settings["profile_seconds"],
            "standstill_mode": standstill_mode,
            "safety": None if safety is None else getattr(safety, "spec", lambda: "custom")(),
        }
        if spec.leader is not None:  # the Gaussian-trained record stays as it was
            context["trained_leader"] = spec.leader.spec()
        atomic_write_json(out / "drive_cycles.json", context)
        summary = write_markdown(out)
        return {"summary": summary, "timings": timings, "k_star": k_star}


def relative_to(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` when inside it (the results stay movable), else as given."""
    try:
        return str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(path)


def summarise(rows: Sequence[Mapping[str, str]]) -> list[dict[str, Any]]:
    """One row per (profile, controller) from the per-vehicle rows of ``drive_cycles.csv``.

    A run is one platoon episode (one seed). ``diverged``: runs that diverged
    (:func:`~v2xplatoon.sim.metrics.diverged`); ``collided_runs``: runs in which some
    follower's gap reached 0 m, of all runs (diverged ones included);
    ``collided_followers``: followers whose gap reached 0 m, of all followers run.
    ``return_per_10s``: the followers' returns summed, then averaged over the runs that did
    not diverge; the other columns are worst cases over followers and those runs. When
    every run diverged the metric columns are ``nan`` (the tables print ``diverged``).
    """
    groups: dict[tuple[str, str], list[Mapping[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["profile"], r["controller"]), []).append(r)
    out = []
    for (profile, ctrl), grp in groups.items():
        seeds = list(dict.fromkeys(r["seed"] for r in grp))
        runs = {s: [r for r in grp if r["seed"] == s] for s in seeds}
        by_run = {
            s: {m: np.array([[csv_float(r[m]) for r in rs]]) for m in FOLLOWER_METRICS}
            for s, rs in runs.items()
        }
        gone = {s for s, m in by_run.items() if diverged(m)[0]}
        kept = [s for s in seeds if s not in gone]
        per_seed = [float(by_run[s]["return_per_10s"].sum()) for s in kept]
        col = {
            m: np.concatenate([by_run[s][m].ravel() for s in kept]) if kept else np.zeros(0)
            for m in FOLLOWER_METRICS
        }
        hits = {s: by_run[s]["collision"].ravel() > 0 for s in seeds}

        def worst(m: str, fn: Any, col: dict[str, np.ndarray] = col) -> float:
            vals = col[m][~np.isnan(col[m])]
            return float(fn(vals)) if vals.size else math.nan

        out.append(
            {
                "profile": profile,
                "controller": ctrl,
                "runs": len(seeds),
                "diverged": f"{len(gone)}/{len(seeds)}",
                "return_per_10s": float(np.mean(per_seed)) if per_seed else math.nan,
                "return_per_10s_worst": float(np.min(per_seed)) if per_seed else math.nan,
                "spacing_offset": worst("spacing_mean", lambda v: np.max(np.abs(v))),
                "spacing_rms": worst("spacing_rms", np.max),
                "spacing_max": worst("spacing_max", np.max),
                "min_gap": worst("min_gap", np.min),
                "min_time_gap": worst("min_time_gap", np.min),
                "collided_runs": f"{sum(h.any() for h in hits.values())}/{len(seeds)}",
                "collided_followers": f"{sum(int(h.sum()) for h in hits.values())}/{len(grp)}",
                "jerk_max": worst("jerk_max", np.max),
                "min_speed": worst("min_speed", np.min),
                "error_amplification": worst("error_amplification", np.max),
                "acc_amplification": worst("acc_amplification", np.max),
            }
        )
    order = {c: i for i, c in enumerate(CONTROLLER_ORDER)}
    profiles = list(dict.fromkeys(r["profile"] for r in rows))
    return sorted(out, key=lambda r: (profiles.index(r["profile"]), order.get(r["controller"], 99)))


def write_markdown(out: str | Path) -> list[dict[str, Any]]:
    """``drive_cycles.md`` and ``drive_cycles_summary.csv`` from the files of ``out``."""
    out = Path(out)
    summary = summarise(read_rows(out / "drive_cycles.csv"))
    write_csv(
        out / "drive_cycles_summary.csv",
        [summary_csv_row(r) for r in summary],
        [k for k, _, _ in SUMMARY_HEADER] + ["runs", "return_per_10s_worst"],
    )
    leader = read_rows(out / "leader_profiles.csv")
    gauss = read_rows(out / "gaussian.csv") if (out / "gaussian.csv").exists() else []
    text = drive_cycles_markdown(
        summary,
        leader,
        gauss,
        read_json(out / "drive_cycles.json"),
        read_json(out / "timings.json"),
    )
    atomic_write_text(out / "drive_cycles.md", text)
    return summary
