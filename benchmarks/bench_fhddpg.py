"""Benchmark one FH-DDPG update (target, critic step, actor step) of an ensemble.

For R = 1, 5, 15, 35 network pairs (paper sizes 400-300-100 and small 64-64,
batch 128, state dimension 5) it reports, side by side in one run:

* the stacked ensemble (:class:`v2xplatoon.fhddpg.update.EnsembleUpdate`):
  pair-updates per second and achieved GFLOP/s, with the hand-written gradients of
  :mod:`v2xplatoon.fhddpg.grads` (``--compile``: wrapped in ``torch.compile``; bf16:
  on bf16 working copies of the weights),
* the same ensemble through autograd and ``torch.optim.Adam`` (bf16: autocast),
* the same maths as a plain one-network-at-a-time PyTorch loop,
* stable-baselines3's ``DDPG.train()`` with the same ``net_arch`` (if installed),
* the fraction of this machine's fp32 (or bf16) matmul peak, measured in the
  same run on a 128x400x300 matmul and on a large one.

FLOPs count the matmuls an update needs: target ``mu'(s')``, ``Q'(s', .)``
forward; critic forward and backward (weight gradients of every layer, input
gradients of every layer but the first); actor forward, critic forward, backward
through the critic to the action (no critic weight gradients) and the actor's
weight and input gradients. Adam and elementwise work are not counted.

Usage::

    python benchmarks/bench_fhddpg.py            # full run, about 4 minutes
    python benchmarks/bench_fhddpg.py --quick    # about 1 minute
    python benchmarks/bench_fhddpg.py --quick --compile --dtypes float32 --sizes small
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch

from v2xplatoon.fhddpg.networks import EnsembleActor, EnsembleCritic, draw_initial
from v2xplatoon.fhddpg.reference import Actor, Critic
from v2xplatoon.fhddpg.update import EnsembleUpdate, cpu_bf16_fast

SIZES = {"paper": (400, 300, 100), "small": (64, 64)}
OBS_DIM, BATCH, U_MAX = 5, 128, 2.6


def mlp_flops(obs_dim: int, hidden: Sequence[int], batch: int) -> dict[str, float]:
    """Matmul FLOPs of one pair update (see module docstring), per pair."""
    a_dims = [obs_dim, *hidden, 1]
    a_layers = [2.0 * batch * i * o for i, o in zip(a_dims[:-1], a_dims[1:], strict=True)]
    c_ins = [obs_dim, *hidden]
    c_ins[1] += 1
    c_layers = [2.0 * batch * i * o for i, o in zip(c_ins, [*hidden, 1], strict=True)]
    fa, fc = sum(a_layers), sum(c_layers)
    target = fa + fc
    critic = fc + fc + (fc - c_layers[0])  # forward, weight grads, input grads (not layer 0)
    actor = fa + fc + (fc - c_layers[0]) + fa + (fa - a_layers[0])
    return {"target": target, "critic": critic, "actor": actor, "total": target + critic + actor}


def timeit(fn: Callable[[], object], min_time: float, min_reps: int = 3) -> float:
    """Seconds per call of ``fn`` (after warm-up), measured for at least ``min_time``."""
    for _ in range(2):
        fn()
    reps, total = 0, 0.0
    while total < min_time or reps < min_reps:
        t0 = time.perf_counter()
        fn()
        total += time.perf_counter() - t0
        reps += 1
    return total / reps


def matmul_peak(m: int, k: int, n: int, dtype: torch.dtype, min_time: float) -> float:
    """GFLOP/s of ``(m, k) @ (k, n)``."""
    a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
    reps = max(1, int(2e8 // (2 * m * k * n)))  # group tiny matmuls to beat timer overhead

    def run() -> None:
        for _ in range(reps):
            torch.mm(a, b)

    return 2.0 * m * k * n * reps / timeit(run, min_time) / 1e9


def ensemble_case(
    members: int, hidden: Sequence[int], bf16: bool, autograd: bool = False, compile: bool = False
) -> Callable[[], None]:
    """One stacked-ensemble update of ``members`` pairs (closure over preallocated data)."""
    dims = [OBS_DIM] * members
    actor, critic = EnsembleActor(dims, hidden, [U_MAX] * members), EnsembleCritic(dims, hidden)
    draw_initial(actor, critic, [torch.Generator().manual_seed(0)] * members)
    engine = EnsembleUpdate(
        actor, critic, 1e-5, 1e-4, bf16=bf16, autograd=autograd, compile=compile
    )
    obs, obs2 = torch.randn(members, BATCH, OBS_DIM), torch.randn(members, BATCH, OBS_DIM)
    action, reward = torch.rand(members, BATCH, 1) * 5 - 2.5, -torch.rand(members, BATCH, 1)

    def update() -> None:
        engine.update(obs, action, reward + engine.target_value(obs2))

    return update


def plain_case(members: int, hidden: Sequence[int], bf16: bool) -> Callable[[], None]:
    """The same maths, one network pair at a time: the reference learner's ``nn.Linear``
    networks (:mod:`v2xplatoon.fhddpg.reference`) and default Adam."""
    torch.manual_seed(0)
    pairs = []
    for _ in range(members):
        actor, critic = Actor(OBS_DIM, hidden, U_MAX), Critic(OBS_DIM, hidden)
        t_actor, t_critic = Actor(OBS_DIM, hidden, U_MAX), Critic(OBS_DIM, hidden)
        t_actor.requires_grad_(False)
        t_critic.requires_grad_(False)
        pairs.append(
            (
                actor,
                critic,
                t_actor,
                t_critic,
                torch.optim.Adam(actor.parameters(), lr=1e-5),
                torch.optim.Adam(critic.parameters(), lr=1e-4),
                list(actor.parameters()),
                torch.randn(BATCH, OBS_DIM),
                torch.randn(BATCH, OBS_DIM),
                torch.rand(BATCH, 1) * 5 - 2.5,
                -torch.rand(BATCH, 1),
            )
        )

    def autocast() -> torch.autocast:
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16)

    def update() -> None:
        for actor, critic, t_actor, t_critic, a_opt, c_opt, a_params, s, s2, a, r in pairs:
            with torch.inference_mode(), autocast():
                y = r + t_critic(s2, t_actor(s2)).float()
            with autocast():
                q = critic(s, a).float()
            loss = (q - y).square().mean()
            c_opt.zero_grad(set_to_none=True)
            loss.backward()
            c_opt.step()
            with autocast():
                objective = critic(s, actor(s)).float().mean()
            a_opt.zero_grad(set_to_none=True)
            (-objective).backward(inputs=a_params)
            a_opt.step()

    return update


def sb3_rate(hidden: Sequence[int], min_time: float) -> float | None:
    """stable-baselines3 DDPG ``train()`` gradient steps per second, or ``None`` if absent."""
    try:
        import gymnasium as gym
        from stable_baselines3 import DDPG
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None

    class _Env(gym.Env[np.ndarray, np.ndarray]):
        observation_space = gym.spaces.Box(-10.0, 10.0, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-U_MAX, U_MAX, (1,), np.float32)

        def reset(
            self, *, seed: int | None = None, options: dict[str, object] | None = None
        ) -> tuple[np.ndarray, dict[str, object]]:
            super().reset(seed=seed)
            return np.zeros(OBS_DIM, np.float32), {}

        def step(
            self, action: np.ndarray
        ) -> tuple[np.ndarray, float, bool, bool, dict[str, object]]:
            return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}

    model = DDPG(
        "MlpPolicy",
        _Env(),
        batch_size=BATCH,
        buffer_size=4096,
        learning_starts=0,
        policy_kwargs={"net_arch": list(hidden)},
        device="cpu",
        seed=0,
    )
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    for _ in range(1024):
        model.replay_buffer.add(
            rng.standard_normal((1, OBS_DIM)).astype(np.float32),
            rng.standard_normal((1, OBS_DIM)).astype(np.float32),
            rng.uniform(-1, 1, (1, 1)).astype(np.float32),
            rng.standard_normal(1).astype(np.float32),
            np.zeros(1),
            [{}],
        )
    steps = 20
    return steps / timeit(lambda: model.train(gradient_steps=steps, batch_size=BATCH), min_time)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short timings (about 1 minute)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument(
        "--members", type=int, nargs="+", default=[1, 5, 15, 35], help="ensemble sizes R"
    )
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    parser.add_argument(
        "--dtypes", nargs="+", default=["float32", "bfloat16"], choices=["float32", "bfloat16"]
    )
    parser.add_argument("--no-plain", action="store_true", help="skip the plain loop")
    parser.add_argument(
        "--compile", action="store_true", help="torch.compile the hand-written float32 update"
    )
    parser.add_argument("--no-sb3", action="store_true", help="skip stable-baselines3")
    parser.add_argument(
        "--min-time",
        type=float,
        default=None,
        help="seconds per measurement (default 2, --quick 0.5)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    min_time = args.min_time if args.min_time is not None else (0.5 if args.quick else 2.0)

    print(
        f"# FH-DDPG update benchmark\n\ntorch {torch.__version__}, {args.threads} thread(s), "
        f"batch {BATCH}, state dim {OBS_DIM}; CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, native bf16 kernels: "
        f"{'yes' if cpu_bf16_fast() else 'no (bf16 runs on slow conversions)'}\n"
    )
    peaks: dict[str, tuple[float, float]] = {}
    for name in args.dtypes:
        dt = torch.float32 if name == "float32" else torch.bfloat16
        shape_peak = matmul_peak(128, 400, 300, dt, min_time)
        big_peak = matmul_peak(2048, 2048, 2048, dt, min_time)
        peaks[name] = (shape_peak, big_peak)
        print(
            f"- {name} matmul peak: {shape_peak:.1f} GFLOP/s (128x400x300), "
            f"{big_peak:.1f} GFLOP/s (2048^3)"
        )
    sb3 = {} if args.no_sb3 else {s: sb3_rate(SIZES[s], min_time) for s in args.sizes}
    if not args.no_sb3 and all(v is None for v in sb3.values()):
        print(
            "- stable-baselines3 not installed: its column is skipped "
            "(pip install stable-baselines3)"
        )
    print()
    print(
        "| nets | dtype | R | ensemble pair-upd/s | GFLOP/s | % peak (128x400x300) | "
        "% peak (2048^3) | autograd pair-upd/s | ensemble / autograd | "
        "plain loop pair-upd/s | ensemble / plain | SB3 steps/s | ensemble / SB3 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for size in args.sizes:
        hidden = SIZES[size]
        flops = mlp_flops(OBS_DIM, hidden, BATCH)["total"]
        for name in args.dtypes:
            bf16 = name == "bfloat16"
            for r in args.members:
                case = ensemble_case(r, hidden, bf16, compile=args.compile)
                ens = r / timeit(case, min_time)
                gflops = ens * flops / 1e9
                auto = r / timeit(ensemble_case(r, hidden, bf16, autograd=True), min_time)
                plain = (
                    math.nan if args.no_plain else r / timeit(plain_case(r, hidden, bf16), min_time)
                )
                sb = sb3.get(size) if name == "float32" else None
                shape_peak, big_peak = peaks[name]
                print(
                    f"| {size} {'-'.join(map(str, hidden))} | {name} | {r} | {ens:,.0f} | "
                    f"{gflops:.1f} | {100 * gflops / shape_peak:.0f} % | "
                    f"{100 * gflops / big_peak:.0f} % | {auto:,.0f} | {ens / auto:.2f}x | "
                    f"{plain:,.0f} | {ens / plain:.2f}x | "
                    f"{'-' if sb is None else f'{sb:,.0f}'} | "
                    f"{'-' if sb is None else f'{ens / sb:.1f}x'} |",
                    flush=True,
                )
    print(
        "\nFLOPs per pair update: "
        + ", ".join(
            f"{s} {mlp_flops(OBS_DIM, SIZES[s], BATCH)['total'] / 1e9:.3f} GFLOP"
            for s in args.sizes
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
