"""The paper's learner against each follower's optimum, and where its actors leave LQR's.

Usage: ``python studies/paper-learner-probes/diagnose.py RUN_FOLDER [RUN_FOLDER ...]`` (finished
``v2xplatoon train`` runs of one platoon follower under P4 or P5, e.g. this folder's probes or the
runs of ``v2xplatoon reproduce paper-learner``).

Every run is evaluated on the validation seed 2022 (200 episodes), whatever its own
``eval_seed``. Per run: the follower, its driveline lag, and each SSDP's optimum (exact, in
the linear platoon with the run's parameters). Per member: its mean return, its gap below
the optimum [%], the test episodes in which it collides, and the RMS difference between its
actions and clipped LQR(P4)'s along LQR's own trajectories (400 episodes of the leader model,
seed 2022) at steps 0, 10, ..., 90 [m/s^2]: where the backward induction goes astray.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

import numpy as np

from v2xplatoon.api import Run
from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.experiments.optimum import optimum_returns
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import rollout

STEPS = tuple(range(0, 100, 10))
"""Decision steps at which the actions are compared."""


def lqr_states(
    run: Run, episodes: int = 400
) -> tuple[dict[str, list[np.ndarray]], list[np.ndarray]]:
    """Along clipped LQR(P4)'s own trajectories (the run's parameters and other followers,
    the validation seed), per step ``k``: the follower's observations ``(episodes, D)``
    under each of the run's SSDPs and LQR's actions ``(episodes,)`` [m/s^2]."""
    spec = run.spec
    task = spec.task("P4", spec.seeds[0])
    p, i = task.params, task.vehicle
    ssdps = {s: spec.task(s, spec.seeds[0]).ssdp for s in spec.ssdps}
    ctrls = {**task.controllers, i: lqr_controller(p, i, "P4")}
    leader = task.leader.sample(np.random.default_rng(VALIDATION_SEED), episodes, p.horizon)
    obs: dict[str, list[np.ndarray]] = {s: [] for s in ssdps}
    act = []
    for k, state, u, _ in rollout.iterate(p, ctrls, leader):
        if k < p.horizon:
            for s, ssdp in ssdps.items():
                obs[s].append(rollout.observe(state, u, ssdp, i))
            act.append(u[:, i])
    return obs, act


def main(argv: Sequence[str] | None = None) -> None:
    """Print one block per run (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="finished `v2xplatoon train` run folders")
    args = ap.parse_args(argv)
    for path in args.runs:
        run = Run(path)
        spec = dataclasses.replace(run.spec, eval_seed=VALIDATION_SEED)
        optimum = {
            name: float(r.mean()) for name, r in optimum_returns(spec, tuple(spec.ssdps)).items()
        }
        p, vehicle = spec.platoon_params(), spec.controlled
        print(
            f"{path}: vehicle {vehicle}, lag {p.driveline_tau[vehicle]} s, optimum "
            + ", ".join(f"{s} {v:.4f}" for s, v in optimum.items())
        )
        obs, act = lqr_states(run)
        summary = run.evaluate(episodes=200, seed=VALIDATION_SEED)
        policies = run.policies()
        print("  member      mean   gap %  collisions  RMS(actor - LQR) at k = " + str(STEPS))
        for (ssdp, seed), pol in policies.items():
            s = summary[f"{ssdp}_seed{seed}"]
            rms = [float(np.sqrt(np.mean((pol.act(obs[ssdp][k], k) - act[k]) ** 2))) for k in STEPS]
            gap = 100 * (optimum[ssdp] - s["mean"]) / abs(optimum[ssdp])
            print(
                f"  {ssdp} s{seed} {s['mean']:9.4f} {gap:7.1f} {s['collisions']:6d}/200  "
                + " ".join(f"{r:.2f}" for r in rms)
            )


if __name__ == "__main__":
    main()
