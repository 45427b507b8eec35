"""Command-line interface: ``v2xplatoon <command> ...`` (see ``v2xplatoon --help``).

Every command turns a ``ValueError`` (bad input, an output folder that cannot be
written or is full, a corrupt file) or a ``MemoryError`` into a one-line message
on stderr and exit status 2, without a traceback; so are jobs that failed on such
an error. Jobs that crashed otherwise
(:class:`~v2xplatoon.runs.backends.JobsFailed`) are listed with their errors,
exit status 1. SIGINT and SIGTERM end a command, and every worker it started,
with a one-line message and exit status 130 or 143; rerunning resumes.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from v2xplatoon.runs.backends import (
    INTERRUPTED_MESSAGE,
    JobsFailed,
    check_workers,
    exit_status,
    interruptible,
)

__all__ = ["main", "build_parser", "COMMANDS", "parse_overrides"]

Handler = Callable[[argparse.Namespace], int]
COMMANDS: dict[str, Handler] = {}
"""Sub-command name -> handler; filled by :func:`command`."""


def command(name: str) -> Callable[[Handler], Handler]:
    """Register ``fn`` as the handler of sub-command ``name``."""

    def deco(fn: Handler) -> Handler:
        COMMANDS[name] = fn
        return fn

    return deco


def _add_evaluate(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        help="roll out test episodes of a reference controller or a trained run folder",
        description="Evaluate a controller on common test episodes and print the controlled "
        "vehicle's performance (sum of the reward scaled by 5e-3, mean and std over episodes).",
    )
    p.add_argument(
        "run_dir",
        nargs="?",
        help="a run folder written by `v2xplatoon train`: every member is evaluated; "
        "--episodes, --seed-run, --channel and --json apply, the flags the run fixes "
        "(--controller, --scenario, --ssdp, --vehicle, --leader-std, --leader, --seed, "
        "--leader-profile) are refused",
    )
    p.add_argument(
        "--controller",
        default=None,
        help="reference controller (see `v2xplatoon controllers list`); default lqr",
    )
    p.add_argument(
        "--scenario", default=None, choices=["two-vehicle", "platoon"], help="default two-vehicle"
    )
    p.add_argument("--ssdp", default=None, help="state space (default P3 two-vehicle, P4 platoon)")
    p.add_argument(
        "--vehicle",
        type=int,
        default=None,
        help="controlled follower (default 1 two-vehicle, 4 platoon)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="test episodes (default 200; with RUN_DIR the run's own eval_episodes)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="test-set seed: the same episodes for every controller and SSDP; default 0",
    )
    p.add_argument(
        "--seed-run",
        type=int,
        default=None,
        help="with RUN_DIR: test-set seed (default: the run's own eval_seed)",
    )
    p.add_argument(
        "--leader-std",
        type=float,
        default=None,
        help="std of the leader's Gaussian input [m/s^2]; default 1.0",
    )
    p.add_argument(
        "--leader",
        default=None,
        metavar="MODEL",
        help="leader input model (docs/leaders.md): iid:std=S (the default, std 1), "
        "gauss-markov:rho=R,std=S, segments:cycles=udds+hwfet[,steps=K], each optionally "
        "followed by /preview:H (the leader broadcasts its next H inputs; SSDP NAME+planH "
        "observes them); lqr-full and optimal-linear are exact under iid and gauss-markov",
    )
    p.add_argument(
        "--leader-profile",
        default=None,
        metavar="NAME|FILE.csv",
        help="leader drives a speed profile (us06, udds, hwfet, wltc3b, sine, step, brake, "
        "stop-and-go, or a CSV of time [s], speed [m/s]); the episode lasts the profile, "
        "one deterministic episode (docs/driving.md)",
    )
    p.add_argument(
        "--channel",
        default=None,
        help="V2X channel every vehicle's V2X fields go through (docs/channel.md), e.g. "
        "delay=2,loss=0.1,burst=3,age=on; default: none (a perfect channel gives the same numbers)",
    )
    p.add_argument(
        "--fallback",
        default=None,
        metavar="age=N[,back=M][,onboard=auto|acc|p1]",
        help="under a channel, the controlled follower switches to on-board control (ACC, or "
        "a P1 policy of the run) while a V2X message it reads is older than N steps, and back "
        "after M fresh steps (docs/channel.md section 10)",
    )
    p.add_argument(
        "--safety",
        default=None,
        metavar="cbf[:PARAMS]",
        help="safety filter on every follower's input (docs/safety.md), e.g. cbf or "
        "cbf:headway=0.5,margin=1,brake=full; its interventions are reported",
    )
    p.add_argument(
        "--standstill",
        default=None,
        choices=["none", "hold"],
        help="what a car does at 0 m/s (docs/model.md §5): none, the paper's linear model "
        "(default with the Gaussian leader), or hold (default with --leader-profile)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar on long roll-outs")


def _rollout_bars(fn: Handler) -> Handler:
    """Run ``fn`` with a bar on stderr per long roll-out (unless ``--quiet``)."""

    def wrapped(args: argparse.Namespace) -> int:
        from v2xplatoon.runs.progress import rollout_progress

        with rollout_progress(f"{args.command} roll-out", args.quiet):
            return fn(args)

    return wrapped


RUN_DIR_FIXED = {
    "controller": "--controller: not with RUN_DIR; the run's FH-DDPG members are evaluated",
    "scenario": "--scenario: not with RUN_DIR; the run's own scenario ({scenario}) is used",
    "vehicle": "--vehicle: not with RUN_DIR; the run trained vehicle {vehicle}",
    "ssdp": "--ssdp: not with RUN_DIR; every member is evaluated (SSDPs {ssdps})",
    "leader_std": "--leader-std: not with RUN_DIR; the run's own leader model "
    "(leader_std {leader_std}) is used",
    "leader": "--leader: not with RUN_DIR; the run's own leader model is used",
    "seed": "--seed: not with RUN_DIR; its test-set seed is --seed-run "
    "(default: the run's eval_seed {eval_seed})",
    "leader_profile": "--leader-profile: not with RUN_DIR; trained policies drive profiles in "
    "`v2xplatoon reproduce drive-cycles --platoon-dir DIR` (docs/driving.md)",
    "standstill": "--standstill: not with RUN_DIR; the run's own model ({standstill}) is used",
}
"""``evaluate RUN_DIR``: the flags it refuses, because the run fixes what they set. It
applies ``--episodes``, ``--seed-run``, ``--channel`` (with the run's age setting) and
``--json``."""


def _check_seed(flag: str, seed: int | None) -> None:
    if seed is not None and seed < 0:
        raise ValueError(f"{flag}: must be an integer >= 0, got {seed}")


@command("evaluate")
@_rollout_bars
def _evaluate(args: argparse.Namespace) -> int:
    from v2xplatoon.control.registry import make_task_controller
    from v2xplatoon.scenarios import make_task
    from v2xplatoon.sim.evaluation import evaluate_task
    from v2xplatoon.sim.leader import leader_spec
    from v2xplatoon.sim.ssdp import without_age

    channel = _channel_arg(args.channel)
    fallback = _fallback_arg(args.fallback)
    safety = _safety_arg(args.safety)
    _check_seed("--seed", args.seed)
    _check_seed("--seed-run", args.seed_run)
    if args.run_dir is not None:
        return _evaluate_run_dir(args, channel, fallback)
    if args.seed_run is not None:
        raise ValueError("--seed-run: only with RUN_DIR; the test-set seed here is --seed")
    args.controller = args.controller or "lqr"
    args.scenario = args.scenario or "two-vehicle"
    args.seed = 0 if args.seed is None else args.seed
    if args.leader is not None and args.leader_std is not None:
        raise ValueError("--leader-std: not with --leader; give the std in the model (iid:std=S)")
    if args.leader is not None and args.leader_profile is not None:
        raise ValueError("--leader: not with --leader-profile (one deterministic drive cycle)")
    args.leader_std = 1.0 if args.leader_std is None else args.leader_std
    args.episodes = 200 if args.episodes is None else args.episodes
    if args.leader_profile is not None:
        if args.channel is not None:
            raise ValueError("--channel: not available with --leader-profile (drive cycles)")
        if fallback is not None:
            raise ValueError("--fallback: not available with --leader-profile (no channel)")
        return _evaluate_profile(args)
    if fallback is not None and channel is None:
        raise ValueError(_FALLBACK_NEEDS_CHANNEL)
    params = None
    if args.standstill is not None:
        from v2xplatoon.scenarios import scenario_params

        params = scenario_params(args.scenario).replace(standstill_mode=args.standstill)
    task = make_task(
        args.scenario,
        ssdp=args.ssdp,
        vehicle=args.vehicle,
        params=params,
        leader_std=args.leader_std,
        leader=_leader_arg(args.leader, args.scenario),
        channel=channel,
    )
    if task.ssdp.age_max:  # reference controllers ignore ages: build them on the base SSDP
        import dataclasses

        task = dataclasses.replace(task, ssdp=without_age(task.ssdp))
    ctrl = make_task_controller(args.controller, task, args.leader_std)
    if fallback is not None:
        from v2xplatoon.control.fallback import onboard_reference, with_fallback

        onboard = onboard_reference(args.controller, task, fallback, args.leader_std)
        wrapped = with_fallback(ctrl, onboard, fallback, task)
        ctrl = wrapped
    res = evaluate_task(task, ctrl, args.episodes, args.seed, safety)
    out = {
        "controller": args.controller,
        "scenario": args.scenario,
        "ssdp": task.ssdp.name,
        **res.summary(),
    }
    if task.channel is None or task.channel.is_perfect:  # the norm of the channel-free loop
        from v2xplatoon.control.string_stability import linear_hinf, stationary_step

        step = stationary_step(args.controller, task.params.horizon)
        hinf = linear_hinf(task.params, {**task.controllers, task.vehicle: ctrl}, step)
        if hinf is not None:
            out["string_stability_hinf"] = hinf
    if task.channel is not None:
        out["channel"] = task.channel.spec()
    if fallback is not None:
        law = getattr(onboard, "name", type(onboard).__name__)
        out["fallback"] = {**fallback.to_dict(), "onboard_law": law, **wrapped.stats()}
    if args.leader is not None:
        out["leader"] = leader_spec(task.leader)
    if args.standstill is not None:
        out["standstill_mode"] = task.params.standstill_mode
    if safety is not None:
        out["safety"] = safety.spec()
    _emit(out, args.json)
    return 0


_FALLBACK_NEEDS_CHANNEL = (
    "--fallback: needs a channel (--channel, or a run trained under one); without one every "
    "V2X message is fresh"
)


def _fallback_arg(text: str | None) -> Any:
    """``--fallback`` text -> FallbackConfig or ``None``."""
    from v2xplatoon.control.fallback import parse_fallback

    try:
        return parse_fallback(text)
    except ValueError as exc:
        raise ValueError(f"--fallback: {exc}") from None


def _leader_config(text: str | None, platoon_dir: str | None) -> Any:
    """``reproduce drive-cycles --leader`` text -> the chain's ``[leader]`` table, or ``None``."""
    from v2xplatoon.sim.leader import LeaderConfig

    if text is None:
        return None
    if platoon_dir is not None:
        raise ValueError("--leader: not with --platoon-dir (its runs' own leader is used)")
    return LeaderConfig.of(_leader_arg(text, "platoon"))


def _leader_arg(text: str | None, scenario: str) -> Any:
    """``--leader`` text -> LeaderModel on the scenario's parameters, or ``None``."""
    from v2xplatoon.scenarios import scenario_params
    from v2xplatoon.sim.leader import parse_leader

    if text is None:
        return None
    try:
        return parse_leader(text, scenario_params(scenario))
    except ValueError as exc:
        raise ValueError(f"--leader: {exc}") from None


def _evaluate_run_dir(args: argparse.Namespace, channel: Any, fallback: Any = None) -> int:
    """``evaluate RUN_DIR``: every member of a trained run on its test set (or
    ``--seed-run``'s), under its own channel or ``channel`` (``--channel``, parsed); flags
    the run fixes are refused (:data:`RUN_DIR_FIXED`)."""
    from v2xplatoon.runs.spec import read_spec
    from v2xplatoon.runs.train import evaluate_run_dir

    given = [name for name in RUN_DIR_FIXED if getattr(args, name) is not None]
    if "leader_profile" in given:  # needs nothing of the run
        raise ValueError(RUN_DIR_FIXED["leader_profile"])
    spec = read_spec(args.run_dir)
    if given:
        raise ValueError(
            RUN_DIR_FIXED[given[0]].format(
                standstill=spec.platoon_params().standstill_mode,
                scenario=spec.scenario,
                vehicle=spec.controlled,
                ssdps=",".join(spec.ssdps),
                leader_std=spec.leader_std,
                eval_seed=spec.eval_seed,
            )
        )
    if fallback is not None and (channel or spec.channel) is None:
        raise ValueError(_FALLBACK_NEEDS_CHANNEL)
    result = evaluate_run_dir(
        args.run_dir,
        episodes=args.episodes,
        seed=args.seed_run,
        channel=channel,
        safety=_safety_arg(args.safety),
        fallback=fallback,
    )
    channel = channel or spec.channel
    result["scenario"] = spec.scenario
    if channel is not None:
        result["channel"] = channel.spec()
    if args.json:
        print(json.dumps(result))
        return 0
    for name, s in result["members"].items():
        row = {**s, "controller": "FH-DDPG", "ssdp": name, "scenario": spec.scenario}
        _emit({**row, "channel": result.get("channel")}, False)
    return 0


def _safety_arg(text: str | None) -> Any:
    """``--safety`` text -> SafetyFilter or ``None``."""
    from v2xplatoon.control.safety import parse_safety

    try:
        return parse_safety(text)
    except ValueError as exc:
        raise ValueError(f"--safety: {str(exc).removeprefix('safety: ')}") from None


def _channel_arg(text: str | None) -> Any:
    """``--channel`` text -> ChannelConfig or ``None``: parsed here, once."""
    from v2xplatoon.sim.channel import parse_channel

    try:
        return parse_channel(text)
    except ValueError as exc:
        raise ValueError(f"--channel: {exc}") from None


def _evaluate_profile(args: argparse.Namespace) -> int:
    """``evaluate --leader-profile``: one episode of the profile's length (docs/driving.md)."""
    from v2xplatoon.driving import evaluate_profile
    from v2xplatoon.sim.profiles import PROFILE_STANDSTILL

    out = evaluate_profile(
        args.scenario,
        args.leader_profile,
        args.controller,
        ssdp=args.ssdp,
        vehicle=args.vehicle,
        standstill_mode=args.standstill or PROFILE_STANDSTILL,
        safety=_safety_arg(args.safety),
    )
    if args.json:
        print(json.dumps(out))
        return 0
    _emit(out, False)
    lead = out["leader"]
    print(
        f"  profile {out['profile']}: {out['steps']} steps ({out['steps'] * out['dt']:.0f} s); "
        f"leader input clipped on {100 * lead['clipped_fraction']:.1f} % of steps, "
        f"leader speed error RMS {lead['speed_error_rms']:.3f} m/s "
        f"(max {lead['speed_error_max']:.3f} m/s)"
    )
    print(f"  wall time of the roll-out {out['wall_s']:.2f} s")
    for row in out["vehicles"]:
        row = {k: float("nan") if v is None else v for k, v in row.items()}
        print(
            f"  vehicle {row['vehicle']}: return {row['return']:.4f}, RMS e_p "
            f"{row['spacing_rms']:.3f} m, max |e_p| {row['spacing_max']:.3f} m, min gap "
            f"{row['min_gap']:.2f} m, min time gap {row['min_time_gap']:.2f} s, max jerk "
            f"{row['jerk_max']:.2f} m/s^3, min speed {row['min_speed']:.3f} m/s"
        )
    return 0


def _emit(out: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(out))
        return
    label = f"{out.get('controller', 'run')} on {out.get('ssdp', '?')}"
    if out.get("channel"):
        label += f" [channel {out['channel']}]"
    if out.get("leader"):
        label += f" [leader {out['leader']}]"
    print(
        f"{label} ({out.get('scenario', '')}, vehicle {out['vehicle']}): "
        f"performance {out['mean']:.4f}, std {out['std']:.4f} over {out['episodes']} episodes "
        f"(seed {out['seed']})"
    )
    print(f"  min gap {out['min_gap']:.2f} m, episodes with a collision: {out['collisions']}")
    if "interventions" in out:
        print(
            f"  safety filter {out.get('safety', '')}: acted on {out['interventions']} steps "
            f"({100 * out['intervention_rate']:.2f} %), mean reduction "
            f"{out['intervention_mean']:.3f} m/s^2, max {out['intervention_max']:.3f} m/s^2"
        )
    if out.get("spacing_amplification"):
        amp = ", ".join(f"{a:.3f}" for a in out["spacing_amplification"])
        print(f"  spacing-error amplification |e_p,i|/|e_p,i-1| for i = 2..N-1: {amp}")
    if out.get("string_stability_hinf"):
        hinf = ", ".join(f"{a:.3f}" for a in out["string_stability_hinf"])
        print(f"  H-infinity norm of E_p,i / E_p,i-1 (linear loop, unclipped): {hinf}")
    if out.get("fallback"):
        fb = out["fallback"]
        print(
            f"  fallback age={fb['age']},back={fb['back']} to {fb['onboard_law']}: "
            f"{100 * fb['onboard_fraction']:.1f} % of decisions on board, "
            f"{fb['switches']:.2f} switches per episode"
        )


def _add_ssdp(sub: Any) -> None:
    p = sub.add_parser("ssdp", help="list the registered state spaces (SSDPs)")
    p.add_argument("action", choices=["list"])
    p.add_argument("--vehicle", type=int, default=4, help="observer for the platoon dimension")


@command("ssdp")
def _ssdp(args: argparse.Namespace) -> int:
    from v2xplatoon.sim.params import paper_platoon
    from v2xplatoon.sim.ssdp import SSDP_REGISTRY, fields_text

    followers = paper_platoon().n_vehicles - 1
    if not 1 <= args.vehicle <= followers:
        raise ValueError(
            f"--vehicle: must be a follower of the paper's platoon, 1..{followers}, "
            f"got {args.vehicle}"
        )
    print(f"{'name':<6} {'topology':<17} {'dim 2-veh':>9} {'dim platoon':>11}  fields")
    for name, s in SSDP_REGISTRY.items():
        fields = fields_text(s)
        dims = []
        for i, n in ((1, 2), (args.vehicle, 6)):
            try:
                dims.append(str(s.dim(i, n)))
            except ValueError:
                dims.append("-")
        print(f"{name:<6} {s.topology:<17} {dims[0]:>9} {dims[1]:>11}  {fields}")
    print(f"(platoon dimension for vehicle {args.vehicle} of the paper's 6-vehicle platoon)")
    return 0


def _add_controllers(sub: Any) -> None:
    p = sub.add_parser("controllers", help="list the reference controllers")
    p.add_argument("action", choices=["list"])


@command("controllers")
def _controllers(args: argparse.Namespace) -> int:
    from v2xplatoon.control.registry import CONTROLLERS

    for name, (_, text) in CONTROLLERS.items():
        print(f"{name:<15} {text}")
    return 0


def _add_report(sub: Any) -> None:
    p = sub.add_parser("report", help="build report.md and a self-contained report.html")
    p.add_argument("dir", help="a results folder (e.g. a reproduce --out folder)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


@command("report")
def _report(args: argparse.Namespace) -> int:
    from v2xplatoon.experiments.report import build_report

    md, page = build_report(args.dir, quiet=args.quiet)
    print(f"wrote {md} and {page}")
    return 0


def _add_backend_args(p: Any) -> None:
    p.add_argument(
        "--backend",
        default="process",
        choices=["serial", "process", "ray"],
        help="where jobs run (default: a process pool, one worker per core; ray: "
        "RAY_ADDRESS or a local Ray)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="pool size, at least 1 (default: cores)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_train(sub: Any) -> None:
    p = sub.add_parser("train", help="train an FH-DDPG ensemble from a TOML config (resumable)")
    p.add_argument("--config", required=True, help="TOML file (see README: train config)")
    p.add_argument("--out", required=True, help="run folder; rerun to resume")
    _add_backend_args(p)


@contextmanager
def _claimed(
    args: argparse.Namespace, name: str, settings: dict[str, Any], compare: bool = True
) -> Iterator[None]:
    """Hold ``--out`` for command ``name`` (its marker and lock, :func:`claim_folder`) and
    record the session in its provenance.json; a folder that is refused records nothing."""
    from v2xplatoon.provenance import recording
    from v2xplatoon.runs.folder import claim_folder

    with (
        claim_folder(args.out, name, settings, compare=compare),
        recording(args.out, args.backend, args.workers),
    ):
        yield


@command("train")
def _train(args: argparse.Namespace) -> int:
    from v2xplatoon.api import as_spec, train

    spec = as_spec(args.config)
    # the settings are checked against config.json by the run itself: compare the command only
    with _claimed(args, "train", {"config": spec.to_dict()}, compare=False):
        run = train(spec, args.out, backend=args.backend, workers=args.workers, quiet=args.quiet)
    for name, s in run.summary().items():
        print(f"{name}: performance {s['mean']:.4f} (std {s['std']:.4f})")
    print(f"results in {args.out}")
    return 0


def _add_reproduce(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="reproduce a table of the paper with its figures")
    p.add_argument(
        "experiment",
        choices=[
            "two-vehicle",
            "platoon",
            "platoon-ablation",
            "paper-learner",
            "channel",
            "drive-cycles",
            "emergency-braking",
            "leader-memory",
            "leader-memory-trained",
        ],
    )
    p.add_argument(
        "--preset",
        default="quick",
        choices=["smoke", "quick", "paper", "full"],
        help="smoke, quick, paper (two-vehicle, platoon, platoon-ablation), smoke or paper "
        "(paper-learner), full (channel); smoke or quick (leader-memory, "
        "leader-memory-trained)",
    )
    p.add_argument("--out", required=True, help="results folder; rerun to resume")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override an FH-DDPG field of the preset, e.g. --set dtype=bfloat16",
    )
    p.add_argument(
        "--rows",
        default=None,
        help="platoon-ablation only: comma-separated row names (default all)",
    )
    p.add_argument("--ssdps", default="P4,P5", help="platoon-ablation only: vehicle 4's SSDPs")
    p.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="RUN_DIR",
        help="platoon-ablation only: a finished run folder whose members a row may read "
        "instead of training (e.g. a reproduce platoon folder's runs/vehicle4_linear)",
    )
    p.add_argument(
        "--platoon-dir",
        default=None,
        help="drive-cycles, emergency-braking: an existing `reproduce platoon` results folder "
        "whose vehicle 1-5 P4 policies are driven (default: train them in OUT/platoon with "
        "the platoon preset)",
    )
    p.add_argument(
        "--leader",
        default=None,
        metavar="MODEL",
        help="drive-cycles: the leader model the platoon's FH-DDPG trains under when no "
        "--platoon-dir is given, e.g. segments:cycles=udds+hwfet (docs/leaders.md; default "
        "the paper's Gaussian leader); k* is chosen behind it",
    )
    p.add_argument(
        "--safety",
        default=None,
        metavar="cbf[:PARAMS]",
        help="drive-cycles: also drive every controller through this safety filter (rows "
        "NAME+CBF; docs/safety.md); emergency-braking: the filter compared (default "
        "cbf:latch=on)",
    )
    p.add_argument(
        "--standstill",
        default=None,
        choices=["none", "hold"],
        help="drive-cycles: what a car does at 0 m/s on the profiles (docs/model.md §5); "
        "default hold",
    )
    _add_backend_args(p)


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (VALUE as JSON, else a string) -> dict."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set: needs KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


REPRODUCE_FILTER_FLAGS = {
    "safety": ("drive-cycles", "emergency-braking"),
    "standstill": ("drive-cycles",),
    "leader": ("drive-cycles",),
}
"""``reproduce`` flags that only some experiments take (emergency-braking always holds at
standstill, docs/emergency-braking.md §2)."""


@command("reproduce")
def _reproduce(args: argparse.Namespace) -> int:
    settings: dict[str, Any] = {"preset": args.preset, "set": parse_overrides(args.set)}
    if args.experiment in PLATOON_DIR_EXPERIMENTS and args.platoon_dir is not None:
        from pathlib import Path

        settings["platoon_dir"] = str(Path(args.platoon_dir).resolve())
    for flag, allowed in REPRODUCE_FILTER_FLAGS.items():  # recorded when given: older
        if getattr(args, flag) is not None:  # folders still match
            if args.experiment not in allowed:
                raise ValueError(f"--{flag}: only with reproduce {' or '.join(allowed)}")
            settings[flag] = getattr(args, flag)
    with _claimed(args, f"reproduce {args.experiment}", settings):
        return _reproduce_in(args)


def _reproduce_in(args: argparse.Namespace) -> int:
    if args.experiment in PLATOON_DIR_EXPERIMENTS:
        return PLATOON_DIR_EXPERIMENTS[args.experiment](args)
    overrides = parse_overrides(args.set)
    common = {
        "backend": args.backend,
        "workers": args.workers,
        "quiet": args.quiet,
        "overrides": overrides,
    }
    if args.experiment == "two-vehicle":
        from v2xplatoon.experiments.two_vehicle import reproduce_two_vehicle

        reproduce_two_vehicle(args.out, args.preset, **common)
        table = "table3.md"
    elif args.experiment == "platoon":
        from v2xplatoon.experiments.platoon import reproduce_platoon

        reproduce_platoon(args.out, args.preset, **common)
        table = "table6.md"
    elif args.experiment == "paper-learner":
        from v2xplatoon.experiments.paper_learner import reproduce_paper_learner

        reproduce_paper_learner(args.out, args.preset, **common)
        table = "table.md"
    elif args.experiment == "channel":
        from v2xplatoon.experiments.channel_exp import reproduce_channel

        reproduce_channel(args.out, args.preset, **common)
        table = "channel.md"
    elif args.experiment == "leader-memory":
        from v2xplatoon.experiments.leader_memory import reproduce_leader_memory

        if overrides:
            raise ValueError("--set: leader-memory uses the two-vehicle preset's learner as is")
        common.pop("overrides")
        reproduce_leader_memory(args.out, args.preset, **common)
        table = "leader_memory.md"
    elif args.experiment == "leader-memory-trained":
        from v2xplatoon.experiments.leader_memory_trained import (
            reproduce_leader_memory_trained,
        )

        if overrides:
            raise ValueError("--set: leader-memory-trained uses the platoon preset's learner")
        common.pop("overrides")
        reproduce_leader_memory_trained(args.out, args.preset, **common)
        table = "leader_memory_trained.md"
    else:
        from v2xplatoon.experiments.ablation import reproduce_ablation

        rows = None if args.rows is None else args.rows.split(",")
        ssdps = args.ssdps.split(",")
        reproduce_ablation(
            args.out, args.preset, rows=rows, ssdps=ssdps, reuse=args.reuse, **common
        )
        table = "ablation.md"
    from pathlib import Path

    print(Path(args.out, table).read_text())
    print(f"results in {args.out}")
    return 0


def _reproduce_drive_cycles(args: argparse.Namespace) -> int:
    from pathlib import Path

    from v2xplatoon.experiments.drive_cycles import reproduce_drive_cycles
    from v2xplatoon.sim.profiles import PROFILE_STANDSTILL

    if args.set:
        raise ValueError("--set: drive-cycles trains with the platoon preset as it is")
    reproduce_drive_cycles(
        args.out,
        args.preset,
        platoon_dir=args.platoon_dir,
        backend=args.backend,
        workers=args.workers,
        quiet=args.quiet,
        safety=_safety_arg(args.safety),
        standstill_mode=args.standstill or PROFILE_STANDSTILL,
        leader=_leader_config(args.leader, args.platoon_dir),
    )
    print(Path(args.out, "drive_cycles.md").read_text())
    print(f"results in {args.out}")
    return 0


def _reproduce_emergency_braking(args: argparse.Namespace) -> int:
    from pathlib import Path

    from v2xplatoon.experiments.emergency_braking import (
        DEFAULT_SAFETY,
        reproduce_emergency_braking,
    )

    if args.set:
        raise ValueError("--set: emergency-braking trains with the platoon preset as it is")
    _safety_arg(args.safety)  # a bad --safety fails before any training
    reproduce_emergency_braking(
        args.out,
        args.preset,
        platoon_dir=args.platoon_dir,
        safety=args.safety or DEFAULT_SAFETY,
        backend=args.backend,
        workers=args.workers,
        quiet=args.quiet,
    )
    print(Path(args.out, "emergency_braking.md").read_text())
    print(f"results in {args.out}")
    return 0


PLATOON_DIR_EXPERIMENTS: dict[str, Handler] = {
    "drive-cycles": _reproduce_drive_cycles,
    "emergency-braking": _reproduce_emergency_braking,
}
"""The reproductions that drive a ``reproduce platoon`` folder's policies (``--platoon-dir``)."""


def _add_theorems(sub: Any) -> None:
    p = sub.add_parser("theorems", help="check Lemmas 1-3 with optimal(-linear) policies and CIs")
    p.add_argument(
        "--results", default=None, help="a results folder: also each DRL run's gap to its reference"
    )
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--leader-std", type=float, default=1.0)
    p.add_argument("--json", action="store_true")


@command("theorems")
def _theorems(args: argparse.Namespace) -> int:
    from v2xplatoon.control.theorems import check_theorems
    from v2xplatoon.experiments.theorem_checks import EXACT_NOTE, drl_gaps, gaps_markdown

    res = check_theorems(leader_std=args.leader_std, episodes=args.episodes, seed=args.seed)
    gaps = drl_gaps(args.results) if args.results else []
    if args.json:
        print(json.dumps({"theorems": res.to_dict(), "gaps": gaps}))
        return 0
    print(res.to_markdown())
    print(EXACT_NOTE)
    if gaps:
        print("\nDRL results against their references (paired on each run's test set):\n")
        print(gaps_markdown(gaps))
    return 0


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser(
        "analyze",
        help="value of V2X information: conditional KL (eq38, Fig 7), each SSDP's best "
        "linear feedback behind the trained predecessors (best-linear), or string stability "
        "of linear controllers",
    )
    p.add_argument("analysis", choices=["value-of-information", "best-linear", "string-stability"])
    p.add_argument(
        "dir",
        nargs="?",
        help="value-of-information, best-linear: platoon results folder (reproduce platoon "
        "--out); outputs go here. string-stability: optional output folder (CSV, JSON, "
        "Markdown, figure)",
    )
    p.add_argument(
        "--predecessors",
        default="trained",
        choices=["trained", "lqr"],
        help="vehicles 1-3: trained policies from DIR, or clipped LQR(P4)",
    )
    p.add_argument("--seed-run", type=int, default=None, help="training seed of vehicles 1-3")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0, help="Monte-Carlo seed")
    p.add_argument("--leader-std", type=float, default=1.0, help="with --predecessors lqr")
    p.add_argument("--methods", default="gaussian,knn,histogram")
    p.add_argument("--shuffles", type=int, default=5)
    p.add_argument(
        "--fit-episodes",
        type=int,
        default=2000,
        help="best-linear: episodes of the validation seed the feedback is fitted on",
    )
    g = p.add_argument_group("string-stability (docs/references.md section 11)")
    g.add_argument("--controller", default="lqr", help="a linear reference controller")
    g.add_argument("--scenario", default="platoon", choices=["two-vehicle", "platoon"])
    g.add_argument("--ssdp", default=None, help="default P3 two-vehicle, P4 platoon")
    g.add_argument(
        "--vehicle",
        type=int,
        default=None,
        help="only this follower runs --controller, the others clipped LQR(P4) (as in "
        "evaluate); default: every follower runs it",
    )
    g.add_argument(
        "--quantity",
        default="e_p",
        choices=["e_p", "acc", "u"],
        help="ratio of spacing errors (default), accelerations or inputs",
    )
    g.add_argument(
        "--step",
        type=int,
        default=None,
        help="step whose gains are used (default 0; K/2 for optimal-linear)",
    )
    g.add_argument("--out", default=None, help="output folder (the same as DIR)")
    g.add_argument("--json", action="store_true", help="print one JSON object")


@command("analyze")
def _analyze(args: argparse.Namespace) -> int:
    if args.analysis == "string-stability":
        return _analyze_string_stability(args)
    if args.dir is None:
        raise ValueError(f"dir: {args.analysis} needs a platoon results folder")
    if args.out is not None:
        raise ValueError(f"--out: {args.analysis} writes into DIR")
    if args.analysis == "best-linear":
        return _best_linear(args)
    from v2xplatoon.experiments.voi_exp import run_value_of_information, trained_predecessors

    if args.predecessors == "trained":
        params, ctrls, leader, source = trained_predecessors(args.dir, args.seed_run)
    else:
        from v2xplatoon.control.lqr import lqr_controller
        from v2xplatoon.sim.leader import make_leader
        from v2xplatoon.sim.params import paper_platoon

        params = paper_platoon()
        ctrls = {j: lqr_controller(params, j, "P4") for j in (1, 2, 3)}
        leader, source = make_leader(params, args.leader_std), "clipped LQR(P4)"
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    run_value_of_information(
        args.dir,
        params,
        ctrls,
        leader,
        4,
        args.episodes,
        args.seed,
        methods,
        shuffles=args.shuffles,
        source=source,
    )
    from pathlib import Path

    print(Path(args.dir, "fig7_readings.md").read_text())
    print(f"wrote fig7_kl.csv, fig7_kl.png, fig7_readings.md in {args.dir}")
    return 0


def _best_linear(args: argparse.Namespace) -> int:
    from pathlib import Path

    from v2xplatoon.experiments.voi_trained import run_best_linear

    if args.fit_episodes < 1:
        raise ValueError(f"--fit-episodes: must be >= 1, got {args.fit_episodes}")
    run_best_linear(args.dir, args.fit_episodes, progress=lambda m: print(f"fitting {m}"))
    print(Path(args.dir, "voi_trained.md").read_text())
    print(f"wrote voi_trained.csv, voi_trained.md in {args.dir}")
    return 0


def _analyze_string_stability(args: argparse.Namespace) -> int:
    from v2xplatoon.experiments.string_stability_exp import (
        FILES,
        analyze_string_stability,
        write_string_stability,
    )

    result, setting = analyze_string_stability(
        args.controller,
        args.scenario,
        args.ssdp,
        args.vehicle,
        args.quantity,
        args.step,
        args.leader_std,
    )
    if args.dir is not None and args.out is not None and args.dir != args.out:
        raise ValueError(f"--out: given twice, as DIR {args.dir!r} and --out {args.out!r}")
    out = args.out or args.dir
    if out is not None:
        write_string_stability(result, setting, out)
    if args.json:
        print(json.dumps({**setting, **result.to_dict()}))
        return 0
    print(result.to_markdown(f"## String stability: {setting['platoon']}"))
    if out is not None:
        print(f"wrote {', '.join(FILES)} in {out}")
    return 0


def _add_publish(sub: Any) -> None:
    p = sub.add_parser(
        "publish",
        help="copy a results folder's small tables, figures and data into a shareable folder",
        description="Copy the top-level *.md, *.csv, *.png and *.json files of RESULTS_DIR "
        "(not runs/) into DEST, e.g. docs/results/two-vehicle; larger files are skipped.",
    )
    p.add_argument("results", help="a results folder (e.g. a reproduce --out folder)")
    p.add_argument("dest", help="destination folder (created if missing)")
    p.add_argument(
        "--max-mb", type=float, default=1.0, help="skip files larger than this (default 1 MB)"
    )


@command("publish")
def _publish(args: argparse.Namespace) -> int:
    from v2xplatoon.experiments.publish import publish

    done = publish(args.results, args.dest, max_bytes=int(args.max_mb * 1e6))
    for path, size in done.skipped:
        print(f"skipped {path.name}: {size / 1e6:.3g} MB > {args.max_mb:g} MB")
    names = ", ".join(p.name for p in done.copied)
    print(f"copied {len(done.copied)} file(s) to {args.dest}: {names}")
    return 0


PARSER_BUILDERS: list[Callable[[Any], None]] = [
    _add_analyze,
    _add_theorems,
    _add_train,
    _add_reproduce,
    _add_evaluate,
    _add_ssdp,
    _add_controllers,
    _add_report,
    _add_publish,
]
"""Functions adding sub-parsers; other modules may append their own."""


def _add_import(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import a module (dotted name or FILE.py) before the command, e.g. one that "
        "registers controllers or SSDPs (docs/python-api.md); repeatable",
    )


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="v2xplatoon",
        description="DRL platoon control with V2X information (Lei et al., IEEE TVT 2022).",
    )
    _add_import(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in PARSER_BUILDERS:
        add(sub)
    return parser


def _user_error(exc: JobsFailed) -> str | None:
    """One line for jobs that failed on bad input or a resource fault (a ``ValueError`` such
    as a full disk or a corrupt checkpoint; the rest not run because of them), else ``None``:
    a crash keeps the full per-job listing."""
    failed = [o for o in exc.outcomes if o.status == "failed"]
    causes = [o for o in failed if not o.error.startswith("not run:")]
    lines = [o.error.strip().splitlines()[-1] if o.error.strip() else "" for o in causes]
    pattern = re.compile(r"^(?:ValueError|v2xplatoon(?:\.\w+)+Error): (.*)$")
    found = [pattern.match(line) for line in lines]
    if not causes or not all(found):
        return None
    first = f"{causes[0].job.name}: {found[0].group(1)}"  # type: ignore[union-attr]
    more = len(failed) - 1
    return first + (f" (and {more} more job(s) failed; rerun to retry them)" if more else "")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``v2xplatoon`` console script."""
    # --import first, so the modules may add commands (PARSER_BUILDERS) and registry entries
    pre = argparse.ArgumentParser(add_help=False)
    _add_import(pre)
    try:
        for name in pre.parse_known_args(argv)[0].imports:
            from v2xplatoon.api import import_module

            import_module(name)
    except ValueError as exc:
        print(f"v2xplatoon --import: error: {exc}", file=sys.stderr)
        return 2
    args = build_parser().parse_args(argv)
    try:
        with interruptible():  # SIGTERM ends the command as Ctrl-C does
            check_workers(getattr(args, "workers", None))
            return COMMANDS[args.command](args)
    except ValueError as exc:
        print(f"v2xplatoon {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except JobsFailed as exc:
        user = _user_error(exc)
        if user is not None:
            print(f"v2xplatoon {args.command}: error: {user}", file=sys.stderr)
            return 2
        print(f"v2xplatoon {args.command}: {exc}", file=sys.stderr)
        return 1
    except MemoryError as exc:  # sizes no estimate guards (evaluate checks its own first)
        print(
            f"v2xplatoon {args.command}: error: out of memory ({exc}); use fewer episodes or "
            "a shorter horizon",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM (Interrupted)
        print(INTERRUPTED_MESSAGE, file=sys.stderr)
        return exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
