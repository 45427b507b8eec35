"""Vehicle 1 of the platoon on P4: where a trained run's actions and critics leave LQR's.

Usage: ``python studies/platoon-probes/v1_bias.py RUN_FOLDER`` (a finished
``v2xplatoon train`` run of vehicle 1 with two passes, e.g.
``results/probes/v1-b64-p2e400-seeds5-9``).

Along clipped LQR(P4)'s own trajectories (400 episodes of the training leader
model, the validation seed 2022), per member:

* ``pass 1`` / ``pass 2``: the mean over the episodes of the actor's action minus
  LQR's [m/s^2] at every second step 0..38 (pass 1's actors from the run's
  ``checkpoints/step_KKK.pt``, pass 2's from its policy file), and for pass 2 the
  std of that difference over the episodes, steps 6..35;
* at steps 5, 10, 20, 30, 45 (100 episodes): the mean over the states of the
  critic's maximum over the action (grid of 261 actions in [-2.6, 2.6]) minus LQR's
  action, and of ``Q(s, actor) - Q(s, LQR)`` in the critic's true units.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch

from v1_gains import lqr_trajectories, parse_args  # this folder's script (on the path when run)
from v2xplatoon.runs.spec import load_policies


def main(argv: Sequence[str] | None = None) -> None:
    """Print the action offsets and critic readings of every member (see the module doc)."""
    run = parse_args(argv, __doc__.splitlines()[0]).run  # a run with its step checkpoints
    task, _, obs, act = lqr_trajectories()
    p = task.params
    grid = np.linspace(-2.6, 2.6, 261)
    for member, ((_, seed), pol) in enumerate(sorted(load_policies(run).items())):
        first = copy.deepcopy(pol)
        for k in range(p.horizon - 1):
            weights = torch.load(f"{run}/checkpoints/step_{k:03d}.pt", weights_only=False)
            layers = [
                (weights[f"actor.{i}.weight"][member], weights[f"actor.{i}.bias"][member])
                for i in range(len(pol.actor))
            ]
            first.set_actor_step(k, layers)
        for name, actor in (("pass 1", first), ("pass 2", pol)):
            diff = [actor.act(obs[k], k) - act[k] for k in range(0, 40, 2)]
            print(f"seed {seed} {name}:", " ".join(f"{d.mean():+.2f}" for d in diff))
        spread = [np.std(pol.act(obs[k], k) - act[k]) for k in range(6, 36)]
        print(f"seed {seed} pass 2 std, steps 6-35: {min(spread):.2f}..{max(spread):.2f}")
        for k in (5, 10, 20, 30, 45):
            o, a_lqr = obs[k][:100], act[k][:100]
            q = np.stack([pol.critic_value(k, o, np.full(len(o), a)) for a in grid], axis=1)
            gain = pol.critic_value(k, o, pol.act(o, k)) - pol.critic_value(k, o, a_lqr)
            print(
                f"seed {seed} step {k}: argmax Q - LQR {np.mean(grid[q.argmax(1)] - a_lqr):+.2f}"
                f" m/s^2, Q(actor) - Q(LQR) {gain.mean():+.1e}"
            )


if __name__ == "__main__":
    main()
