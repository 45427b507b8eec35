"""An adaptive-budget run beside its fixed-budget twin, member by member (studies/adaptive-budget).

Usage::

    python studies/adaptive-budget/compare.py ADAPTIVE FIXED --reference R [--reference ...]

``ADAPTIVE`` and ``FIXED`` are run folders written by ``v2xplatoon train`` (``eval.json`` and
``metrics.csv``) of the same members. ``R`` is the optimum's average return on the same test
set (the validation seed's episodes): one value for every SSDP (e.g. ``v2xplatoon evaluate
--controller lqr --seed 2022 --json`` for the two-vehicle table), or ``SSDP=VALUE`` once per
SSDP (each SSDP's own optimum). Per SSDP the script prints both runs' updates per member
(summed over the steps), their averages and gaps below ``R``, and the paired difference
``ADAPTIVE - FIXED`` over the seeds with its 95 % t-interval; then both runs' training seconds
(``metrics.csv``, the ensemble's wall time per step summed).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from v2xplatoon.stats import paired_difference


def returns(folder: Path) -> dict[tuple[str, int], float]:
    """``(ssdp, seed) ->`` the member's average return on the run's test set."""
    rows = json.loads((folder / "eval.json").read_text()).values()
    return {(r["ssdp"], int(r["seed"])): float(r["mean"]) for r in rows}


def metrics(folder: Path) -> list[dict[str, str]]:
    with (folder / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def updates(folder: Path) -> dict[tuple[str, int], int]:
    """``(ssdp, seed) ->`` updates the member trained over every step (``episodes`` where the
    run has no ``updates`` column: the fixed budget)."""
    out: dict[tuple[str, int], int] = {}
    for r in metrics(folder):
        key = (r["ssdp"], int(r["seed"]))
        out[key] = out.get(key, 0) + int(r.get("updates") or r["episodes"])
    return out


def seconds(folder: Path) -> float:
    """The run's training seconds (one value per step and pass)."""
    steps = {(r["k"], r.get("pass", "1")): float(r["seconds"]) for r in metrics(folder)}
    return sum(steps.values())


def _reference(item: str) -> tuple[str | None, float]:
    """``"VALUE"`` -> ``(None, value)``, ``"SSDP=VALUE"`` -> ``(ssdp, value)``."""
    name, _, value = item.rpartition("=")
    try:
        return name or None, float(value)
    except ValueError:
        raise SystemExit(f"--reference: needs VALUE or SSDP=VALUE, got {item!r}") from None


def main(argv: Sequence[str] | None = None) -> None:
    """Print the comparison (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("adaptive", type=Path, help="run folder of the adaptive budget")
    ap.add_argument("fixed", type=Path, help="run folder of the fixed budget")
    ap.add_argument(
        "--reference",
        action="append",
        required=True,
        metavar="[SSDP=]VALUE",
        help="the optimum's average (for every SSDP, or SSDP=VALUE per SSDP; repeatable)",
    )
    args = ap.parse_args(argv)
    refs = dict(_reference(item) for item in args.reference)
    new, old = returns(args.adaptive), returns(args.fixed)
    used_new, used_old = updates(args.adaptive), updates(args.fixed)
    common = sorted(set(new) & set(old))
    if not common:
        raise SystemExit("no member (SSDP, seed) in both runs")
    print("gap = (reference - average) / |reference|\n")
    print(
        "| SSDP | seeds | updates adaptive | updates fixed | reference | adaptive average | gap "
        "| fixed average | gap | adaptive - fixed (95 % CI) |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for ssdp in sorted({s for s, _ in common}):
        ref = refs.get(ssdp, refs.get(None))
        if ref is None:
            raise SystemExit(f"--reference: none for {ssdp}; give {ssdp}=VALUE")
        seeds = [seed for s, seed in common if s == ssdp]
        a = np.array([new[(ssdp, seed)] for seed in seeds])
        b = np.array([old[(ssdp, seed)] for seed in seeds])
        ua = np.mean([used_new[(ssdp, seed)] for seed in seeds])
        ub = np.mean([used_old[(ssdp, seed)] for seed in seeds])
        gaps = [100 * (ref - x.mean()) / abs(ref) for x in (a, b)]
        print(
            f"| {ssdp} | {','.join(map(str, seeds))} | {ua:,.0f} | {ub:,.0f} | {ref:.4f} "
            f"| {a.mean():.4f} "
            f"| {gaps[0]:.2f} % | {b.mean():.4f} | {gaps[1]:.2f} % | {paired_difference(a, b)} |"
        )
    total_new = sum(used_new[m] for m in common)
    total_old = sum(used_old[m] for m in common)
    t_new, t_old = seconds(args.adaptive), seconds(args.fixed)
    print(
        f"\nupdates: {total_new:,} adaptive, {total_old:,} fixed ({total_new / total_old:.2f}x); "
        f"training seconds: {t_new:.0f} adaptive, {t_old:.0f} fixed ({t_new / t_old:.2f}x)"
    )


if __name__ == "__main__":
    main()
