"""The prepared check of the ``device = "cuda"`` path, for a session that is lent a GPU.

One command, a few minutes, everything a README line needs:

1. **Agreement**: an ensemble of the platoon ``quick`` preset's networks (64-64 actors,
   128-128 critics, paired batches of 64) trains the same updates from the same weights
   and batches on the CPU and on the device (float32, TF32 off), plain and with both
   distinct-state options; prints the largest weight difference (float rounding only).
2. **Throughput**: pair-updates per second of one update (critic and actor step) on the
   device beside the CPU in the same run, for the platoon preset's networks at R = 5 and
   35 and the Table 2 networks at R = 15, float32 and bfloat16 (CUDA synchronised around
   every timing).
3. **The paper preset's time per table**: one step of the two-vehicle ``paper`` ensemble
   (R = 15, E = ``--episodes``) on the device through the trainer
   (``benchmarks/bench_paper_step.py``), projected to its 99 steps.
4. **End to end**: ``reproduce two-vehicle --preset smoke --set device=DEVICE`` in a
   temporary folder.

``--device cpu`` runs the same script on the CPU (the tests do, with ``--tiny``), so
its logic stays checked on machines without a GPU.

Usage::

    python benchmarks/gpu_check.py                  # device cuda, about 5 minutes
    python benchmarks/gpu_check.py --episodes 500   # a shorter paper step
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from bench_fhddpg import timeit
from bench_paper_step import one_step  # same folder: run as `python benchmarks/...`
from flop_bound import Shape, batches, engine
from v2xplatoon.cli import main as cli_main


def platoon(members: int, distinct: bool = False) -> Shape:
    """The platoon ``quick`` preset's networks (64-64 actors, 128-128 critics, paired batches
    of 64, state width 10), optionally with both distinct-state options."""
    return Shape(members, 10, (64, 64), (128, 128), 64, True, distinct, distinct)


PAPER = Shape(15, 5, (400, 300, 100), (400, 300, 100), 128, False, False)
"""Table 2's networks at the two-vehicle state width, batches of 128, R = 15."""


def agreement(device: str, updates: int) -> list[tuple[str, float]]:
    """Largest weight difference between CPU and ``device`` after ``updates`` updates."""
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    rows = []
    for distinct in (False, True):
        shape = platoon(5, distinct)
        cpu, dev = engine(shape), engine(shape, device)
        for obs, act, tgt in batches(shape, updates):
            cpu.update(obs, act, tgt)
            dev.update(obs.to(device), act.to(device), tgt.to(device))
        theirs = [*dev.actor.parameters(), *dev.critic.parameters()]
        ours = [*cpu.actor.parameters(), *cpu.critic.parameters()]
        pairs = zip(ours, theirs, strict=True)
        worst = max(float((a - b.cpu()).detach().abs().max()) for a, b in pairs)
        rows.append(("both distinct-state options" if distinct else "plain", worst))
    return rows


def rate(shape: Shape, device: str, bf16: bool, min_time: float) -> float:
    """Pair-updates per second of an ensemble update of ``shape`` on one fixed batch (timed
    ten updates at a time, the device synchronised after each ten)."""
    eng = engine(shape, device, bf16)
    obs, act, tgt = (t.to(device) for t in batches(shape, 1)[0])
    sync: Callable[[], None] = (
        torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    )

    def ten() -> None:
        for _ in range(10):
            eng.update(obs, act, tgt)
        sync()

    return 10 * shape.members / timeit(ten, min_time)


def throughput(device: str, sizes: Sequence[tuple[str, Shape]], min_time: float) -> list[str]:
    """Markdown rows: pair-updates/s on ``device`` beside the CPU, float32 and bfloat16."""
    rows = []
    # a CPU without bf16 units warns that bf16 is slow there: its column shows how slow
    warnings.filterwarnings("ignore", "dtype bfloat16", RuntimeWarning)
    for name, shape in sizes:
        for bf16 in (False, True):
            dev, cpu = (rate(shape, d, bf16, min_time) for d in (device, "cpu"))
            dtype = "bfloat16" if bf16 else "float32"
            rows.append(
                f"| {name} | {shape.members} | {dtype} | {dev:,.0f} | {cpu:,.0f} "
                f"| {dev / cpu:.2f}x |"
            )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--episodes", type=int, default=5000, help="E of the timed paper step")
    ap.add_argument("--tiny", action="store_true", help="minimal sizes (the tests' CPU run)")
    args = ap.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_check: no CUDA device here (torch.cuda.is_available() is False)")
        return 2
    name = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else "cpu"
    print(
        f"torch {torch.__version__}, device {args.device} ({name}), "
        f"{torch.get_num_threads()} CPU thread(s)\n"
    )

    updates, min_time = (3, 0.01) if args.tiny else (50, 1.0)
    print(f"| CPU against {args.device}, {updates} updates | largest weight difference |")
    print("|---|---:|")
    for label, worst in agreement(args.device, updates):
        print(f"| {label} | {worst:.2e} |")

    sizes = (
        [("platoon quick", platoon(5))]
        if args.tiny
        else [("platoon quick", platoon(5)), ("platoon quick", platoon(35)), ("Table 2", PAPER)]
    )
    print(f"\n| networks | R | dtype | {args.device} pair-upd/s | cpu pair-upd/s | ratio |")
    print("|---|---:|---|---:|---:|---:|")
    for row in throughput(args.device, sizes, min_time):
        print(row)

    members, episodes = (3, 4) if args.tiny else (15, args.episodes)
    seconds = one_step(members, episodes, "float32", args.device)
    print(
        f"\npaper preset, two-vehicle, R = {members}, E = {episodes}: {seconds:.1f} s per step, "
        f"{99 * seconds * 5000 / episodes / 3600:.2f} h projected per table (99 steps, E = 5000)"
    )

    with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
        code = cli_main(
            [
                "reproduce",
                "two-vehicle",
                "--preset",
                "smoke",
                "--set",
                f"device={args.device}",
                "--out",
                out,
                "--quiet",
                "--backend",
                "serial",
            ]
        )
        ok = code == 0 and (Path(out) / "table3.csv").exists()
    print(
        f"\nreproduce two-vehicle --preset smoke --set device={args.device}: "
        + ("ok" if ok else "FAILED")
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
