"""The latched filter's ``grace`` and ``recover``, chosen on the validation seed.

For each ``--safety`` text: the emergency-braking campaign (both platoons, both channels,
every controller, with the filter; the lossy channel's losses drawn from the validation
seed) and the cost of safety on 200 validation-seed Gaussian episodes of the paper's
platoon, per controller (FH-DDPG: every seed of ``--platoon-dir``, time-indexed actors).
Prints one line per filter: the cost per controller [%] and (without ``--costs-only``) the
filtered runs that collided per platoon and their smallest gap (docs/safety.md §4).

    python studies/safety/latch_grid.py --platoon-dir results/platoon \\
        --filters "cbf:brake=full;cbf:latch=on;cbf:latch=on,grace=2"
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path

from v2xplatoon.control.safety import parse_safety
from v2xplatoon.experiments.drive_cycles import trained_policies
from v2xplatoon.experiments.emergency_braking import (
    EB_PRESETS,
    FILTERS,
    gaussian_cost,
    run_campaign,
)
from v2xplatoon.seeds import VALIDATION_SEED


def main(argv: Sequence[str] | None = None) -> None:
    """Print each filter's campaign collisions and Gaussian cost (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--platoon-dir", required=True, help="a `reproduce platoon` folder")
    ap.add_argument("--filters", default="cbf:latch=on", help="';'-separated --safety texts")
    ap.add_argument("--k-star", type=int, default=50, help="the FH-DDPG actor deployed")
    ap.add_argument("--preset", default="quick", choices=sorted(EB_PRESETS))
    ap.add_argument("--costs-only", action="store_true", help="skip the campaign")
    args = ap.parse_args(argv)
    spec, fh = trained_policies(Path(args.platoon_dir))
    spec = dataclasses.replace(spec, eval_seed=VALIDATION_SEED)
    base, seed = spec.platoon_params(), VALIDATION_SEED
    for text in filter(None, (t.strip() for t in args.filters.split(";"))):
        flt = parse_safety(text)
        costs = {
            f"{r['controller']}{'' if r['seed'] == '-' else r['seed']}": r["cost_percent"]
            for r in gaussian_cost(spec, fh, flt)
        }
        line = f"{text}: Gaussian cost " + ", ".join(f"{n} {c:.2f} %" for n, c in costs.items())
        if not args.costs_only:
            rows, _ = run_campaign(base, fh, args.k_star, EB_PRESETS[args.preset], flt, seed)
            on = [r for r in rows if r["filter"] == FILTERS[1]]
            hits = {
                pl: f"{sum(r['collided'] for r in on if r['platoon'] == pl)}/"
                f"{sum(1 for r in on if r['platoon'] == pl)}"
                for pl in dict.fromkeys(r["platoon"] for r in on)
            }
            low = min(r["min_gap"] for r in on)
            line += f"; campaign collided {hits}, min gap {low:.2f} m"
        print(line, flush=True)


if __name__ == "__main__":
    main()
