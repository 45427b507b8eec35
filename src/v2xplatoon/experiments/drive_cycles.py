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
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2xplatoon.control.deploy import RecedingActor, platoon_controllers, select_k_star
from v2xplatoon.experiments.common import run_all
from v2xplatoon.experiments.platoon import FOLLOWERS, plan
from v2xplatoon.experiments.presets import QUICK_DDPG, preset
from v2xplatoon.io import atomic_write_json, atomic_write_text, read_rows, write_csv
from v2xplatoon.runs.folder import run_dir, vehicle_run_name
from v2xplatoon.runs.spec import TrainSpec, policy_for_seed, read_spec
from v2xplatoon.sim.leader import make_leader
from v2xplatoon.sim.metrics import FOLLOWER_METRICS, driving_metrics, per_vehicle_rows
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.profiles import (
    PROFILE_NAMES,
    SpeedProfile,
    derive_leader_inputs,
    get_profile,
    profile_params,
)
from v2xplatoon.sim.rollout import Controller, Trajectory, rollout

__all__ = [
    "DRIVE_PRESETS",
    "CONTROLLER_ORDER",
    "FIGURE_PROFILES",
    "reproduce_drive_cycles",
    "summarise",
    "write_markdown",
]

CONTROLLER_ORDER = ("FH-DDPG", "DDPG", "LQR", "MPC", "CACC")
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

SERIES_COLUMNS = ("controller", "vehicle", "t", "speed", "gap", "spacing_error")
ROW_COLUMNS = ("profile", "controller", "seed", "vehicle", *FOLLOWER_METRICS)


def _train_platoon(
    out: Path, preset_name: str, backend: str, workers: int | None, quiet: bool
) -> Path:
    """Train vehicles 1..5 on P4 with the platoon preset (chain runs 1-5 of reproduce platoon)."""
    cfg = preset("platoon", preset_name)
    root = out / "platoon"
    chain = plan(root, cfg["spec"]).chain
    run_all(chain, "platoon FH-DDPG (vehicles 1-5, P4)", backend, workers, quiet)
    return root


def _trained_policies(platoon_dir: Path) -> tuple[TrainSpec, dict[int, dict[int, Any]]]:
    """``(spec of vehicle 1's run, seed -> vehicle -> FHDDPGPolicy)`` from a platoon folder."""
    folders = {j: run_dir(platoon_dir, vehicle_run_name(j)) for j in FOLLOWERS}
    for j, folder in folders.items():
        if not folder.exists():
            raise ValueError(
                f"platoon_dir: {platoon_dir} has no run {folder.name} (vehicle {j}); pass the "
                "--out folder of `v2xplatoon reproduce platoon`"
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


def _truncate(profile: SpeedProfile, seconds: float | None) -> SpeedProfile:
    if seconds is None or profile.duration <= seconds:
        return profile
    keep = profile.time <= seconds
    return SpeedProfile(profile.name, profile.time[keep], profile.speed[keep], profile.source)


def _series(traj: Trajectory, params: PlatoonParams, controller: str, stride: int) -> list[dict]:
    from v2xplatoon.sim.metrics import gap_series

    gap = gap_series(traj, params)[::stride, 0]
    rows = []
    steps = np.arange(traj.velocity.shape[0])[::stride]
    for j in range(params.n_vehicles):
        v = traj.velocity[::stride, 0, j]
        e = traj.spacing_error[::stride, 0, j]
        for i, k in enumerate(steps):
            rows.append(
                {
                    "controller": controller,
                    "vehicle": j,
                    "t": round(float(k * params.dt), 6),
                    "speed": f"{v[i]:.4f}",
                    "gap": "" if j == 0 else f"{gap[i, j - 1]:.4f}",
                    "spacing_error": "" if j == 0 else f"{e[i]:.4f}",
                }
            )
    return rows


def reproduce_drive_cycles(
    out_dir: str | Path,
    preset_name: str = "quick",
    platoon_dir: str | Path | None = None,
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    profiles: Sequence[str] = PROFILE_NAMES,
) -> dict[str, Any]:
    """Run the experiment (module docstring); returns the summary rows and timings.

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
    if platoon_dir is None:
        platoon_dir = _train_platoon(out, preset_name, backend, workers, quiet)
        timings["train_fhddpg_s"] = time.perf_counter() - start
    spec, fh = _trained_policies(Path(platoon_dir))
    base = spec.platoon_params()
    t0 = time.perf_counter()
    ddpg = _ddpg_policies(out, base, spec.leader_std, settings["ddpg"])
    timings["train_ddpg_s"] = time.perf_counter() - t0

    # k*: long Gaussian-leader episodes from the paper's initial state (not the test profiles)
    t0 = time.perf_counter()
    horizon = next(iter(next(iter(fh.values())).values())).horizon
    cands = settings["k_candidates"] or sorted({0, (horizon - 1) // 2, horizon - 2})
    cands = [k for k in cands if 0 <= k <= horizon - 2]
    leader = make_leader(base, spec.leader_std)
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
    k_star = max(cands, key=lambda k: mean_by_k[k])
    write_csv(out / "k_selection.csv", sel_rows, ["seed", "k", "platoon_return_per_10s", "min_gap"])
    timings["select_k_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_csv(out / "gaussian.csv", _gaussian_rows(spec, fh, ddpg), GAUSSIAN_COLUMNS)
    timings["gaussian_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    lead_rows: list[dict[str, Any]] = []
    for name in profiles:
        prof = _truncate(get_profile(name), settings["profile_seconds"])
        drive = derive_leader_inputs(prof, base)
        p = profile_params(base, drive)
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
            if name in FIGURE_PROFILES and (ctrl_name != "FH-DDPG" or run_seed == min(fh)):
                stride = 1 if drive.horizon <= 2000 else 10
                series += _series(traj, p, ctrl_name, stride)
        if series:
            write_csv(out / f"series_{prof.name}.csv", series, SERIES_COLUMNS)
    timings["evaluate_s"] = time.perf_counter() - t0
    write_csv(out / "drive_cycles.csv", rows, ROW_COLUMNS)
    lead_cols = ["profile", "steps"] + [c for c in lead_rows[0] if c not in ("profile", "steps")]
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
        "platoon_dir": _relative(Path(platoon_dir), out),
        "seeds": list(fh),
        "k_star": k_star,
        "k_mean": mean_by_k,
        "horizon": horizon,
        "k_episodes": settings["k_episodes"],
        "k_horizon": settings["k_horizon"],
        "profile_seconds": settings["profile_seconds"],
    }
    atomic_write_json(out / "drive_cycles.json", context)
    summary = write_markdown(out)
    return {"summary": summary, "timings": timings, "k_star": k_star}


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` when inside it (the results stay movable), else as given."""
    try:
        return str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(path)


def _f(x: str) -> float:
    return float(x) if x not in ("", "nan") else math.nan


def summarise(rows: Sequence[Mapping[str, str]]) -> list[dict[str, Any]]:
    """One row per (profile, controller) from the per-vehicle rows of ``drive_cycles.csv``.

    ``return_per_10s``: the followers' returns summed, then averaged over seeds; the other
    columns are worst cases over followers and seeds; ``collisions``: followers whose gap
    reached 0 (all seeds counted) of all followers run.
    """
    groups: dict[tuple[str, str], list[Mapping[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["profile"], r["controller"]), []).append(r)
    out = []
    for (profile, ctrl), grp in groups.items():
        seeds = sorted({r["seed"] for r in grp})
        per_seed = [sum(_f(r["return_per_10s"]) for r in grp if r["seed"] == s) for s in seeds]
        col = {m: np.array([_f(r[m]) for r in grp]) for m in FOLLOWER_METRICS}

        def worst(m: str, fn: Any, col: dict[str, np.ndarray] = col) -> float:
            vals = col[m][~np.isnan(col[m])]
            return float(fn(vals)) if vals.size else math.nan

        out.append(
            {
                "profile": profile,
                "controller": ctrl,
                "runs": len(seeds),
                "return_per_10s": float(np.mean(per_seed)),
                "return_per_10s_worst": float(np.min(per_seed)),
                "spacing_offset": float(np.nanmax(np.abs(col["spacing_mean"]))),
                "spacing_rms": worst("spacing_rms", np.max),
                "spacing_max": worst("spacing_max", np.max),
                "min_gap": worst("min_gap", np.min),
                "min_time_gap": worst("min_time_gap", np.min),
                "collisions": f"{int(col['collision'].sum())}/{len(grp)}",
                "jerk_max": worst("jerk_max", np.max),
                "min_speed": worst("min_speed", np.min),
                "error_amplification": worst("error_amplification", np.max),
                "acc_amplification": worst("acc_amplification", np.max),
            }
        )
    order = {c: i for i, c in enumerate(CONTROLLER_ORDER)}
    profiles = list(dict.fromkeys(r["profile"] for r in rows))
    return sorted(out, key=lambda r: (profiles.index(r["profile"]), order.get(r["controller"], 99)))


SUMMARY_HEADER = (
    ("profile", "profile", "{}"),
    ("controller", "controller", "{}"),
    ("return_per_10s", "return per 10 s (5 followers)", "{:.4f}"),
    ("spacing_offset", "max abs mean e_p [m]", "{:.3f}"),
    ("spacing_rms", "RMS e_p [m]", "{:.3f}"),
    ("spacing_max", "max abs e_p [m]", "{:.3f}"),
    ("min_gap", "min gap [m]", "{:.2f}"),
    ("min_time_gap", "min time gap [s]", "{:.2f}"),
    ("collisions", "collided", "{}"),
    ("jerk_max", "max jerk [m/s^3]", "{:.2f}"),
    ("min_speed", "min speed [m/s]", "{:.2f}"),
    ("error_amplification", "max e_p ratio", "{:.2f}"),
    ("acc_amplification", "max acc ratio", "{:.2f}"),
)


def _fmt(fmt: str, value: Any) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞" if value > 0 else "−∞"
    if isinstance(value, float) and abs(value) >= 1e4:
        return f"{value:.3g}"
    return fmt.format(value)


def summary_markdown(summary: Sequence[Mapping[str, Any]]) -> str:
    """The summary rows as a Markdown table."""
    lines = [
        "| " + " | ".join(h for _, h, _ in SUMMARY_HEADER) + " |",
        "|" + "|".join("---" if i < 2 else "---:" for i in range(len(SUMMARY_HEADER))) + "|",
    ]
    for r in summary:
        lines.append("| " + " | ".join(_fmt(f, r[k]) for k, _, f in SUMMARY_HEADER) + " |")
    return "\n".join(lines)


def _ratio_text(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 100 else f"{x:.2g}"


def _gaussian_ratio(gauss: Sequence[Mapping[str, str]], name: str) -> float:
    mine = [_f(r["return_per_10s"]) for r in gauss if r["controller"] == name]
    ref = [_f(r["return_per_10s"]) for r in gauss if r["controller"] == "LQR"]
    return float(np.mean(mine) / np.mean(ref)) if mine and ref and np.mean(ref) else math.nan


def reading(
    summary: Sequence[Mapping[str, Any]],
    leader: Sequence[Mapping[str, str]],
    gauss: Sequence[Mapping[str, str]] = (),
    context: Mapping[str, Any] | None = None,
) -> list[str]:
    """Sentences answering: do the learned controllers transfer, and where do they fail?

    ``gauss``: the rows of ``gaussian.csv`` (the training distribution), the baseline of
    the transfer question.
    """
    by = {(r["profile"], r["controller"]): r for r in summary}
    profiles = list(dict.fromkeys(r["profile"] for r in summary))
    out = []
    for learned in ("FH-DDPG", "DDPG"):
        ratios, fails = {}, []
        for prof in profiles:
            lr, ref = by.get((prof, learned)), by.get((prof, "LQR"))
            if lr is None or ref is None:
                continue
            ratio = (
                lr["return_per_10s"] / ref["return_per_10s"] if ref["return_per_10s"] else math.nan
            )
            ratios[prof] = ratio
            if not lr["collisions"].startswith("0/") or not math.isfinite(ratio) or ratio > 2.0:
                fails.append(prof)
        if not ratios:
            continue
        finite = {k: v for k, v in ratios.items() if math.isfinite(v)}
        good = sorted(k for k, v in finite.items() if v <= 1.25)
        g = _gaussian_ratio(gauss, learned)
        text = f"**{learned}**: " + (
            f"on its training distribution (Gaussian leader, 10-s episodes) the platoon costs "
            f"{_ratio_text(g)} times clipped LQR(P4); "
            if math.isfinite(g)
            else ""
        )
        text += (
            f"on the profiles {_ratio_text(min(finite.values()))}–"
            f"{_ratio_text(max(finite.values()))} times clipped stationary LQR(P4)"
            if finite
            else "no finite cost on the profiles"
        )
        text += (
            f"; within 25 % of LQR on {len(good)} of {len(ratios)} profiles"
            + (f" ({', '.join(good)})" if good else "")
            + "."
        )
        if len(fails) > 3:
            worst_gap = min(by[(p, learned)]["min_gap"] for p in fails)
            text += (
                f" It fails (more than twice LQR's cost or a collision) on {len(fails)} of "
                f"{len(ratios)} profiles ({', '.join(fails)}); collisions on "
                + ", ".join(
                    f"{p} {by[(p, learned)]['collisions']}"
                    for p in fails
                    if not by[(p, learned)]["collisions"].startswith("0/")
                )
                + f"; smallest gap {_fmt('{:.2f}', worst_gap)} m."
            )
        elif fails:
            detail = [
                f"{p} (cost x{_ratio_text(ratios[p])}, collided {by[(p, learned)]['collisions']}"
                f" against LQR's {by[(p, 'LQR')]['collisions']}, min gap "
                f"{_fmt('{:.2f}', by[(p, learned)]['min_gap'])} m)"
                for p in fails
            ]
            text += (
                " It fails (more than twice LQR's cost or a collision) on "
                + "; ".join(detail)
                + "."
            )
        else:
            text += " It never collides and never costs more than twice LQR."
        out.append(text)
    offsets = {
        c: max((r["spacing_offset"] for r in summary if r["controller"] == c), default=math.nan)
        for c in ("FH-DDPG", "LQR", "MPC", "CACC")
    }
    if math.isfinite(offsets["FH-DDPG"]):
        refs = ", ".join(f"{c} {v:.3f} m" for c, v in offsets.items() if c != "FH-DDPG")
        eq = (context or {}).get("equilibrium_input_max")
        out.append(
            "Steady offsets: the largest mean spacing error of a follower over a whole profile "
            f"is {offsets['FH-DDPG']:.3f} m under FH-DDPG ({refs})"
            + (
                f"; in formation (zero errors and accelerations) actor k* commands up to "
                f"{eq:.2f} m/s², so each learned follower settles where its spacing error "
                "balances that bias"
                if eq is not None
                else ""
            )
            + "."
        )
    for learned in ("FH-DDPG", "DDPG"):
        amp = [
            (p, by[(p, learned)]["acc_amplification"])
            for p in profiles
            if (p, learned) in by and by[(p, learned)]["acc_amplification"] > 1.0 + 1e-3
        ]
        ref_amp = [
            p for p in profiles if (p, "LQR") in by and by[(p, "LQR")]["acc_amplification"] > 1.001
        ]
        if amp:
            out.append(
                f"String stability: under {learned} some follower amplifies its predecessor's "
                f"acceleration (l2 ratio > 1) on {len(amp)} of {len(profiles)} profiles (largest "
                f"{max(a for _, a in amp):.2f} on {max(amp, key=lambda x: x[1])[0]}); clipped "
                f"LQR does on {len(ref_amp)}."
            )
    neg = sorted({r["profile"] for r in summary if r["min_speed"] < -1e-6})
    if neg:
        ctrls = list(dict.fromkeys(r["controller"] for r in summary))
        lowest = []
        for c in ctrls:
            worst = min((r for r in summary if r["controller"] == c), key=lambda r: r["min_speed"])
            if worst["min_speed"] < -1e-6:
                lowest.append(f"{c} {_fmt('{:.2f}', worst['min_speed'])} m/s ({worst['profile']})")
        out.append(
            "Speeds below 0 m/s (the model of eq2-eq4 has no standstill constraint, so a "
            f"follower that comes too close at a stop reverses) occur on {', '.join(neg)}; "
            f"lowest speed per controller: {'; '.join(lowest)}. A real vehicle would hold at "
            "0 m/s instead (docs/driving.md §3)."
        )
    clipped = [r for r in leader if _f(r["clipped_fraction"]) > 0]
    if clipped:
        parts = [
            f"{r['profile']} {100 * _f(r['clipped_fraction']):.1f} % of steps "
            f"(leader speed error max {_f(r['speed_error_max']):.2f} m/s)"
            for r in clipped
        ]
        out.append("The leader's input hit the ±2.6 m/s² bound on " + ", ".join(parts) + ".")
    return out


def write_markdown(out: str | Path) -> list[dict[str, Any]]:
    """``drive_cycles.md`` and ``drive_cycles_summary.csv`` from the files of ``out``."""
    from v2xplatoon.io import read_json

    out = Path(out)
    ctx = read_json(out / "drive_cycles.json")
    summary = summarise(read_rows(out / "drive_cycles.csv"))
    write_csv(
        out / "drive_cycles_summary.csv",
        summary,
        [k for k, _, _ in SUMMARY_HEADER] + ["runs", "return_per_10s_worst"],
    )
    leader = read_rows(out / "leader_profiles.csv")
    gauss = read_rows(out / "gaussian.csv") if (out / "gaussian.csv").exists() else []
    timings = read_json(out / "timings.json")
    seconds = ctx["profile_seconds"]
    lines = [
        "# Drive cycles and manoeuvres: the whole platoon",
        "",
        f"Preset `{ctx['preset']}`; FH-DDPG policies of vehicles 1-5 (P4) from "
        f"`{ctx['platoon_dir']}` (relative to this folder when inside it), seeds "
        f"{ctx['seeds']}, deployed as actor k* = "
        f"{ctx['k_star']} at every step (chosen on {ctx['k_episodes']} Gaussian-leader "
        f"episodes of {ctx['k_horizon']} steps). One deterministic episode per profile"
        + (f", each profile cut to its first {seconds:g} s" if seconds else "")
        + "; the platoon starts in formation at the profile's first speed.",
        "",
        summary_markdown(summary),
        "",
        "return per 10 s = the five followers' scaled returns (eq13 x 5e-3) summed, per 100 "
        "steps, averaged over the FH-DDPG seeds; the other columns are the worst follower "
        "(and seed); mean e_p = a follower's spacing error averaged over the profile; "
        "collided = followers whose gap reached 0 m / followers run; "
        "e_p ratio = ||e_p,i|| / ||e_p,i-1||, acc ratio = ||acc_i|| / ||acc_i-1|| (l2 over "
        "time, from the leader on); min time gap over speeds >= 1 m/s.",
        "",
        "## Reading",
        "",
        *[f"* {s}" for s in reading(summary, leader, gauss, ctx)],
        "",
        "## Leader inputs derived from the profiles",
        "",
        "| profile | steps | clipped steps [%] | clipped amount [m/s] | peak raw input [m/s^2] "
        "| leader speed error RMS [m/s] | max [m/s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in leader:
        lines.append(
            f"| {r['profile']} | {r['steps']} | {100 * _f(r['clipped_fraction']):.1f} | "
            f"{_f(r['clipped_amount']):.2f} | {_f(r['raw_input_peak']):.2f} | "
            f"{_f(r['speed_error_rms']):.3f} | {_f(r['speed_error_max']):.3f} |"
        )
    if gauss:
        lines += [
            "",
            "## On the training distribution",
            "",
            "The whole platoon on the training runs' own test set (Gaussian leader, "
            "the preset's K, the paper's start state); FH-DDPG with its time-indexed actors, "
            "LQR with finite-horizon gains.",
            "",
            "| controller | seed | return per 10 s (5 followers) | episodes with a collision "
            "| min gap [m] |",
            "|---|---|---:|---:|---:|",
        ]
        for r in gauss:
            lines.append(
                f"| {r['controller']} | {r['seed']} | {_fmt('{:.4f}', _f(r['return_per_10s']))} "
                f"| {r['collided_episodes']} | {_fmt('{:.2f}', _f(r['min_gap']))} |"
            )
    lines += [
        "",
        "## Choice of k* (Gaussian-leader episodes, mean over seeds)",
        "",
        "| k | platoon return per 10 s |",
        "|---:|---:|",
    ]
    for k, v in sorted(ctx["k_mean"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {k} | {_fmt('{:.4f}', float(v))} |")
    lines += [
        "",
        "Wall times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ".",
        "",
    ]
    atomic_write_text(out / "drive_cycles.md", "\n".join(lines))
    return summary


def fig_drive_series(csv_path: str | Path, out: str | Path, title: str) -> Path:
    """Speed, gap and spacing error over time per vehicle (rows), one column per controller,
    drawn from a ``series_<profile>.csv`` file."""
    from collections import defaultdict

    from v2xplatoon.experiments.plots import plt, save_figure

    data: dict[str, dict[int, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for r in read_rows(csv_path):
        d = data[r["controller"]][int(r["vehicle"])]
        for key in ("t", "speed", "gap", "spacing_error"):
            d[key].append(_f(r[key]))
    ctrls = [c for c in CONTROLLER_ORDER if c in data] + [
        c for c in data if c not in CONTROLLER_ORDER
    ]
    # y scales per panel: a diverging controller would flatten every other column
    fig, axes = plt.subplots(3, len(ctrls), figsize=(3.2 * len(ctrls), 7.0), sharex=True)
    axes = np.atleast_2d(axes).reshape(3, len(ctrls))
    labels = ("speed [m/s]", "gap [m]", "spacing error e_p [m]")
    for c, ctrl in enumerate(ctrls):
        for j, d in sorted(data[ctrl].items()):
            t = np.array(d["t"])
            axes[0, c].plot(t, d["speed"], lw=0.8, label=f"vehicle {j}")
            if j > 0:
                axes[1, c].plot(t, d["gap"], lw=0.8, color=f"C{j}")
                axes[2, c].plot(t, d["spacing_error"], lw=0.8, color=f"C{j}")
        axes[0, c].set_title(ctrl)
        axes[1, c].axhline(0.0, color="k", lw=0.5)  # gap 0 m: collision
        axes[2, c].set_xlabel("t [s]")
    for row, label in enumerate(labels):
        axes[row, 0].set_ylabel(label)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{title}: the whole platoon (vehicle 0 leads)")
    return save_figure(fig, out)
