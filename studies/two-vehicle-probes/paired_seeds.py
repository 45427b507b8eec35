"""Two trained settings of the same runs compared seed by seed (README "Two-vehicle").

Usage::

    python studies/two-vehicle-probes/paired_seeds.py NEW[,NEW...] OLD[,OLD...] [--reference R]

``NEW`` and ``OLD`` are comma-separated lists of run folders, each holding the
``eval.json`` that ``v2xplatoon train`` writes (for ``reproduce two-vehicle`` the
folder ``OUT/runs/P1-P2-P3_seeds0-1-2-3-4``). Members pair by SSDP and seed; every
member's return is its average over the common test set (200 episodes, the validation seed 2022), so
the seeds' spread carries the training randomness. Per SSDP the script prints both
averages, their gaps below the reference ``R`` (default: clipped LQR(P3), the
``LQR`` row of ``docs/results/two-vehicle/table3.csv``) and the paired difference
``NEW - OLD`` over the seeds with its 95 % t-interval.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from v2xplatoon.stats import paired_difference

TABLE = Path(__file__).resolve().parents[2] / "docs" / "results" / "two-vehicle" / "table3.csv"
"""The published Table 3 (``v2xplatoon publish`` writes it)."""


def members(folders: str) -> dict[tuple[str, int], float]:
    """``(ssdp, seed) -> mean return`` over the ``eval.json`` of every folder."""
    out: dict[tuple[str, int], float] = {}
    for folder in folders.split(","):
        for row in json.loads((Path(folder) / "eval.json").read_text()).values():
            out[(row["ssdp"], int(row["seed"]))] = float(row["mean"])
    return out


def lqr_reference() -> float:
    """Clipped LQR(P3)'s average from the published Table 3."""
    with TABLE.open() as f:
        return next(float(r["average"]) for r in csv.DictReader(f) if r["name"] == "LQR")


def main(argv: Sequence[str] | None = None) -> None:
    """Print the seed-by-seed comparison table (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("new", help="run folders of the new setting, comma-separated")
    ap.add_argument("old", help="run folders of the old setting, comma-separated")
    ap.add_argument("--reference", type=float, default=None, help="default: LQR (P3)")
    args = ap.parse_args(argv)
    ref = lqr_reference() if args.reference is None else args.reference
    new, old = members(args.new), members(args.old)
    common = sorted(set(new) & set(old))
    if not common:
        raise SystemExit("no member (SSDP, seed) in both settings")
    print(f"reference {ref:.4f}; gap = (reference - average) / |reference|")
    print("| SSDP | seeds | new average | gap | old average | gap | new - old (95 % CI) |")
    print("|---|---|---:|---:|---:|---:|---|")
    for ssdp in sorted({s for s, _ in common}):
        seeds = [seed for s, seed in common if s == ssdp]
        a = np.array([new[(ssdp, seed)] for seed in seeds])
        b = np.array([old[(ssdp, seed)] for seed in seeds])
        gaps = [100 * (ref - x.mean()) / abs(ref) for x in (a, b)]
        span = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else seeds
        print(
            f"| {ssdp} | {span} | {a.mean():.4f} | {gaps[0]:.2f} % | {b.mean():.4f} | "
            f"{gaps[1]:.2f} % | {paired_difference(a, b)} |"
        )


if __name__ == "__main__":
    main()
