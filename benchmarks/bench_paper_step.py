"""Wall time of one FH-DDPG step of the `paper` preset (Table 2 networks, E = 5000).

Trains step K-2 of the two-vehicle P1/P2/P3 ensemble (R members) once and
prints seconds per step and the projected time of the 99 steps, for fp32 and,
with --bf16, bfloat16 matmuls, measured in the same run.

    python benchmarks/bench_paper_step.py --members 15 --threads 2 [--episodes 5000] [--bf16]
    python benchmarks/bench_paper_step.py --device cuda   # on a GPU (benchmarks/gpu_check.py)
"""

from __future__ import annotations

import argparse
import time

import torch

from v2xplatoon.fhddpg import FHDDPGTrainer
from v2xplatoon.fhddpg.config import preset
from v2xplatoon.sim import params
from v2xplatoon.sim.task import VehicleTask


def one_step(members: int, episodes: int, dtype: str, device: str = "cpu") -> float:
    """Seconds to train step K-2 of the ``paper`` ensemble of ``members`` runs on ``device``."""
    p = params.two_vehicle()
    ssdps = ("P1", "P2", "P3")
    tasks = [(VehicleTask(p, 1, ssdps[m % 3]), m) for m in range(members)]
    cfg = preset("paper", episodes_per_step=episodes, dtype=dtype, device=device)
    trainer = FHDDPGTrainer(tasks, cfg)
    t0 = time.perf_counter()
    trainer.train_step(p.horizon - 2)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=15)
    ap.add_argument("--episodes", type=int, default=5000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--bf16", action="store_true", help="also time bfloat16")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (the networks; default cpu)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"paper preset, two-vehicle, R = {args.members}, E = {args.episodes}, "
        f"{args.threads} thread(s), device {args.device}"
    )
    print("| dtype | s per step | projected 99 steps [h] | pair-updates/s |")
    print("|---|---:|---:|---:|")
    for dtype in ["float32"] + (["bfloat16"] if args.bf16 else []):
        sec = one_step(args.members, args.episodes, dtype, args.device)
        print(
            f"| {dtype} | {sec:.1f} | {99 * sec / 3600:.2f} | "
            f"{args.members * args.episodes / sec:,.0f} |"
        )


if __name__ == "__main__":
    main()
