"""What each step's critic believes against what its policy really costs, on the box.

Usage: ``python studies/paper-learner-probes/values.py RUN_FOLDER [RUN_FOLDER ...]``
(finished ``v2xplatoon train`` runs of one platoon follower, e.g. this folder's probes or
the runs of ``v2xplatoon reproduce paper-learner``).

At steps k = 0, 10, 30, 50, 70, 90, from ``--states`` start states swept from the run's own
box (as its training swept them; the validation seed 2022, leader inputs of the run's
leader model):

* ``LQR``: the mean return-to-go of clipped LQR(P4) driving the follower from step k on;
* per member, ``true``: the mean return-to-go of the member's own policy from step k on (its
  actors ``mu_k .. mu_K-1``), and ``critic``: its critic's mean ``Q_k(s, mu_k(s))`` on the
  same states.

A critic far below its policy's true value has compounded the errors of the steps after it
(backward induction); a true value far below LQR's is a poor policy.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from v2xplatoon.api import Run
from v2xplatoon.control.lqr import lqr_controller
from v2xplatoon.seeds import VALIDATION_SEED
from v2xplatoon.sim.evaluation import return_to_go

STEPS = (0, 10, 30, 50, 70, 90)
"""Decision steps at which the values are compared."""


def main(argv: Sequence[str] | None = None) -> None:
    """Print one block per run (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="finished `v2xplatoon train` run folders")
    ap.add_argument("--states", type=int, default=1000, help="box start states per step")
    args = ap.parse_args(argv)
    for path in args.runs:
        run = Run(path)
        spec = run.spec
        box = spec.fhddpg_config().box
        policies = run.policies()
        print(f"{path}: vehicle {spec.task('P4', spec.seeds[0]).vehicle}, steps {STEPS}")
        for (ssdp, seed), pol in [(("LQR", None), None), *policies.items()]:
            task = spec.task("P4" if pol is None else ssdp, spec.seeds[0] if seed is None else seed)
            p, i = task.params, task.vehicle
            ctrl = lqr_controller(p, i, "P4") if pol is None else pol
            true, critic = [], []
            for k in STEPS:
                rng = np.random.default_rng([VALIDATION_SEED, k])
                start = task.sample_start(rng, args.states, box)
                leader = task.leader.sample(rng, args.states, p.horizon)
                ctrls = {**task.controllers, i: ctrl}
                true.append(return_to_go(p, ctrls, i, leader, k, start.vehicles).mean())
                if pol is not None:
                    u, obs = task.observe(start, np.clip(leader[:, k], p.u_min, p.u_max), k)
                    critic.append(pol.critic_value(k, obs, pol.act(obs, k)).mean())
            name = "LQR(P4)" if pol is None else f"{ssdp} s{seed}"
            print(f"  {name:9s} true   " + " ".join(f"{v:8.3f}" for v in true))
            if critic:
                print(f"  {'':9s} critic " + " ".join(f"{v:8.3f}" for v in critic))


if __name__ == "__main__":
    main()
