"""Vehicle 4 of the linear platoon: how strongly each trained actor responds to each input.

Usage: ``python studies/platoon-probes/p6_sensitivity.py RUN_FOLDER SSDP`` (a finished
``v2xplatoon train`` run of vehicle 4 without ``[others]``, e.g.
``results/probes/v4lin-p6-seeds0-4 P6``).

The SSDP's exact optimum (``lqr-full``) drives vehicle 4 through 200 episodes of the
training leader model (the validation seed 2022). At every state of steps 10..89 of these
trajectories each member's actor is differentiated with respect to its observation; the
gradient, averaged over the episodes and multiplied by the column's standard deviation at
that step, then averaged over the steps, is the change of the action [m/s^2] per standard
deviation of each input. Columns are named vehicle and quantity (``5e_p``: the spacing error of the
follower behind, which P6 observes and the optimum ignores). The first row is the same
for the optimum itself (linear: finite differences).

A second table compares each actor's first-layer weights at steps 90, 50 and 0 with the
member's initial ones (drawn again from its seed): per group of input rows (own state,
vehicles ahead, follower behind) the norm ratio and the cosine between the two.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from v2xplatoon.control.registry import make_task_controller
from v2xplatoon.fhddpg.members import init_generator
from v2xplatoon.fhddpg.networks import actor_forward, draw_mlp
from v2xplatoon.runs.spec import load_policies
from v2xplatoon.scenarios import make_task
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim import rollout


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line: one finished run folder of vehicle 4 and its SSDP."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a finished `v2xplatoon train` run folder of vehicle 4")
    ap.add_argument("ssdp", help="the run's SSDP, e.g. P6")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    """Print both tables for every member of the run (see the module doc)."""
    args = parse_args(argv)
    run, ssdp = args.run, args.ssdp
    task = make_task("platoon", ssdp=ssdp, vehicle=4)
    p = task.params
    names = [f"{v}{q}" for v, q in task.ssdp.columns(4, p.n_vehicles)]
    leader = task.leader.sample(np.random.default_rng(VALIDATION_SEED), 200, p.horizon)
    print("| actor | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    optimum = make_task_controller("lqr-full", task, 1.0)
    obs = _states(task, optimum, leader)
    per_step = []
    for k in range(10, 90):
        base = optimum.act(obs[k], k)
        step = 1e-4 * np.eye(len(names))
        grad = [(optimum.act(obs[k] + step[j], k) - base) / 1e-4 for j in range(len(names))]
        per_step.append(np.mean(grad, axis=1) * obs[k].std(axis=0))
    print("| lqr-full | " + " | ".join(f"{v:.3f}" for v in np.mean(per_step, axis=0)) + " |")
    for (_, seed), policy in sorted(load_policies(run).items()):
        per_step = []
        for k in range(10, 90):
            x = torch.tensor(obs[k], dtype=torch.float32).unsqueeze(0).requires_grad_(True)
            layers = [(w[k : k + 1], b[k : k + 1]) for w, b in policy.actor]
            scale = torch.full((1, 1, 1), policy.u_max)
            in_scale = None if policy.input_scale is None else policy.input_scale.view(1, 1, -1)
            (grad,) = torch.autograd.grad(actor_forward(layers, x, scale, in_scale).sum(), x)
            per_step.append(grad[0].numpy().mean(axis=0) * obs[k].std(axis=0))
        row = np.mean(per_step, axis=0)
        print(f"| seed {seed} | " + " | ".join(f"{v:.3f}" for v in row) + " |")
    groups = {"own": [0, 1, 2], "ahead": list(range(3, 17)), "behind": list(range(17, len(names)))}
    groups = {g: rows for g, rows in groups.items() if rows}
    print("\n| seed | step | " + " | ".join(f"{g}: norm / initial, cosine" for g in groups) + " |")
    print("|---|---|" + "---|" * len(groups))
    for (_, seed), policy in sorted(load_policies(run).items()):
        widths = [int(w.shape[-1]) for w, _ in policy.actor]
        fan_ins = [len(names)] + widths[:-1]
        initial = draw_mlp(init_generator(seed), fan_ins, widths)[0][0]
        for k in (90, 50, 0):
            trained = policy.actor[0][0][k]
            cells = []
            for rows in groups.values():
                w, w0 = trained[rows], initial[rows]
                cos = float((w * w0).sum() / (w.norm() * w0.norm()))
                cells.append(f"{float(w.norm() / w0.norm()):.2f}, {cos:.2f}")
            print(f"| {seed} | {k} | " + " | ".join(cells) + " |")


def _states(task: Any, controller: Any, leader: Any) -> list[np.ndarray]:
    """Vehicle 4's observations ``(B, d)`` at steps ``0..K-2`` with ``controller`` driving it."""
    controllers = {**task.controllers, 4: controller}
    return [
        rollout.observe(state, u, task.ssdp, 4)
        for k, state, u, _ in rollout.iterate(task.params, controllers, leader)
        if k < task.params.horizon - 1
    ]


if __name__ == "__main__":
    main()
