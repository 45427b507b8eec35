"""The platoon ``quick`` preset's networks: target blocks and compiled updates, side by side.

The platoon ``quick`` preset trains 64-64 actors and 128-128 critics on fresh batches
(of 64 transitions now; this script keeps the 128 its README numbers were measured with),
ensembles of R = 5 (one SSDP, five seeds) to R = 35 (seven SSDPs).
For each R this script measures, in one run and on the same threads:

* ``Q'(s', mu'(s'))`` of 4096 rows per member (one chunk of targets) evaluated in
  blocks of 512 rows per member (the fixed block before) and of
  :func:`v2xplatoon.fhddpg.update.block_rows` rows (now), and checks the values are
  identical;
* one update (critic and actor step) eager and through :func:`torch.compile`, with
  the compile time of the first call.

Usage::

    python benchmarks/bench_preset_nets.py                 # one thread, R = 5 10 15 35
    python benchmarks/bench_preset_nets.py --threads 2 --members 5 35
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import torch

from bench_fhddpg import timeit  # same folder: the scripts run as `python benchmarks/...`
from v2xplatoon.fhddpg import update as update_module
from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.update import EnsembleUpdate, block_rows

OBS_DIM, BATCH, ROWS, U_MAX = 10, 128, 4096, 2.6
ACTOR, CRITIC = (64, 64), (128, 128)


def engine(members: int, compile: bool) -> EnsembleUpdate:
    """An ensemble of the preset's network sizes (same initial weights for every call)."""
    dims = [OBS_DIM] * members
    actor = EnsembleActor(dims, ACTOR, [U_MAX] * members)
    critic = EnsembleCritic(dims, CRITIC)
    draw_initial(actor, critic, [torch.Generator().manual_seed(0)] * members)
    return EnsembleUpdate(actor, critic, 1e-4, 1e-3, compile=compile)


def fixed_blocks(eng: EnsembleUpdate, x: torch.Tensor, rows: int) -> torch.Tensor:
    """``eng.target_value(x)`` in blocks of ``rows`` rows per member."""
    saved = update_module.block_rows
    update_module.block_rows = lambda _members: rows  # type: ignore[assignment]
    try:
        return eng.target_value(x)
    finally:
        update_module.block_rows = saved


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--members", type=int, nargs="+", default=[5, 10, 15, 35])
    parser.add_argument("--min-time", type=float, default=1.0, help="seconds per measurement")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s); actor {ACTOR}, critic {CRITIC}, "
        f"state width {OBS_DIM}, batch {BATCH}, targets of {ROWS} rows per member\n"
    )
    print(
        "| R | block rows | targets, 512-row blocks [ms] | targets, sized blocks [ms] | ratio "
        "| same values | update eager [ms] | update compiled [ms] | ratio | compile [s] |"
    )
    print("|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|")
    for r in args.members:
        eager = engine(r, compile=False)
        x = torch.randn(r, ROWS, OBS_DIM, generator=torch.Generator().manual_seed(1))
        t_fixed = timeit(lambda: fixed_blocks(eager, x, 512), args.min_time)  # noqa: B023
        t_sized = timeit(lambda: eager.target_value(x), args.min_time)  # noqa: B023
        same = torch.equal(fixed_blocks(eager, x, 512), eager.target_value(x))
        obs, action = torch.randn(r, BATCH, OBS_DIM), torch.rand(r, BATCH, 1) * 5 - 2.5
        target = -torch.rand(r, BATCH, 1)
        t_eager = timeit(lambda: eager.update(obs, action, target), args.min_time)  # noqa: B023
        compiled = engine(r, compile=True)
        t0 = time.perf_counter()
        compiled.update(obs, action, target)
        t_compile = time.perf_counter() - t0
        t_comp = timeit(lambda: compiled.update(obs, action, target), args.min_time)  # noqa: B023
        print(
            f"| {r} | {block_rows(r)} | {1e3 * t_fixed:.1f} | {1e3 * t_sized:.1f} | "
            f"{t_fixed / t_sized:.2f}x | {'yes' if same else 'NO'} | {1e3 * t_eager:.2f} | "
            f"{1e3 * t_comp:.2f} | {t_eager / t_comp:.2f}x | {t_compile:.1f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
