"""Vehicle 1 of the platoon on P4: a trained run's actions against clipped LQR(P4)'s.

Usage: ``python studies/platoon-probes/v1_gains.py RUN_FOLDER`` (a finished
``v2xplatoon train`` run of vehicle 1, e.g. ``results/probes/v1-preset``).

Per member: the gap of its average to clipped LQR(P4) on the common test set
(200 episodes, the validation seed 2022), the RMS difference between its actions and LQR's along
LQR's own trajectories (400 episodes of the training leader model, seed 2022), and
the linear feedback that fits its actions best by least squares on those states,
averaged over steps 10..49, beside LQR's (the column order of P4 for vehicle 1:
e_p, e_v, acc, leader acc, leader u).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np

from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.runs.spec import load_policies
from v2xplatoon.scenarios import make_task
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import rollout
from v2xplatoon.sim.evaluation import evaluate_task


def lqr_trajectories() -> tuple[Any, Any, list[Any], list[Any]]:
    """``(task, lqr, obs, act)``: vehicle 1's P4 task, clipped LQR(P4) and, per step, the
    observations ``(400, D)`` and LQR's actions ``(400,)`` along LQR's own trajectories
    (400 episodes of the training leader model, seed 2022)."""
    task = make_task("platoon", ssdp="P4", vehicle=1)
    p = task.params
    lqr = lqr_controller(p, 1, "P4")
    leader = task.leader.sample(np.random.default_rng(VALIDATION_SEED), 400, p.horizon)
    obs, act = [], []
    for k, state, u, _ in rollout.iterate(p, {**task.controllers, 1: lqr}, leader):
        if k < p.horizon:
            obs.append(rollout.observe(state, u, task.ssdp, 1))
            act.append(u[:, 1])
    return task, lqr, obs, act


def parse_args(
    argv: Sequence[str] | None = None, description: str = __doc__.splitlines()[0]
) -> argparse.Namespace:
    """The command line of this folder's vehicle-1 scripts: one finished run folder."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("run", help="a finished `v2xplatoon train` run folder of vehicle 1 on P4")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    """Print the LQR reference and one line per member of the run (see the module doc)."""
    run = parse_args(argv).run
    task, lqr, obs, act = lqr_trajectories()
    ref = evaluate_task(task, lqr, 200, VALIDATION_SEED).returns.mean()
    steps = range(10, 50)
    print(
        f"clipped LQR(P4): {ref:.4f}; its feedback, steps 10-49:",
        np.round(-lqr.gains[10:50].mean(0), 2),
    )
    for (ssdp, seed), pol in sorted(load_policies(run).items()):
        ret = evaluate_task(task, pol, 200, VALIDATION_SEED).returns.mean()
        rms = np.mean([np.sqrt(np.mean((pol.act(obs[k], k) - act[k]) ** 2)) for k in steps])
        fits = [
            np.linalg.lstsq(np.c_[obs[k], np.ones(len(act[k]))], pol.act(obs[k], k), rcond=None)[0]
            for k in steps
        ]
        gain = np.mean(fits, axis=0)[:-1]
        print(
            f"{ssdp} seed {seed}: {ret:.4f} (gap {100 * (ret / ref - 1):.1f} %), "
            f"RMS action difference {rms:.3f} m/s^2, fitted feedback {np.round(gain, 2)}"
        )


if __name__ == "__main__":
    main()
