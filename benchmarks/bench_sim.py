"""Simulator throughput: batched numpy core vs a plain per-episode Python loop.

The paper's 6-vehicle platoon, every follower on clipped LQR with P4
information (observation, gain product, clipping, Euler step, reward: the
same maths in both). Throughput is vehicle-steps per second (B episodes x
K steps x N vehicles / wall time). The plain loop is per episode, so its
throughput does not depend on B; it is measured on ``--plain-episodes``
episodes and the ratio is printed beside every batch size, in one run.

    python benchmarks/bench_sim.py            # B = 1, 1e3, 1e5
    python benchmarks/bench_sim.py --quick    # B = 1, 1e3
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from v2xplatoon.control import lqr
from v2xplatoon.sim import leader, params, rollout


def batched(p: params.PlatoonParams, ctrls: dict, inputs: np.ndarray) -> tuple[float, np.ndarray]:
    """Vehicle 4's returns ``(B,)`` via the batched core (no recording), and the seconds."""
    t0 = time.perf_counter()
    total = np.zeros(inputs.shape[0])
    for _, _, _, r in rollout.iterate(p, ctrls, inputs):
        if r.size:
            total += r[:, 4]
    return time.perf_counter() - t0, total


def plain(
    p: params.PlatoonParams, gains: list[np.ndarray], inputs: np.ndarray
) -> tuple[float, np.ndarray]:
    """The same closed loop, one episode and one vehicle at a time in Python."""
    n, dt = p.n_vehicles, p.dt
    tau, h = list(p.driveline_tau), list(p.time_gap)
    t0 = time.perf_counter()
    returns = np.zeros(inputs.shape[0])
    for b in range(inputs.shape[0]):
        e_p = [0.0] + [p.initial_error[0]] * (n - 1)
        e_v = [0.0] + [p.initial_error[1]] * (n - 1)
        acc = [p.leader_acc0] + [p.initial_error[2]] * (n - 1)
        ret = 0.0
        for k in range(p.horizon):
            u = [min(max(inputs[b, k], p.u_min), p.u_max)] + [0.0] * (n - 1)
            for i in range(1, n):
                obs = (e_p[i], e_v[i], acc[i], acc[i - 1], u[i - 1])
                g = gains[i][k]
                ui = -sum(gi * oi for gi, oi in zip(g, obs, strict=True))
                u[i] = min(max(ui, p.u_min), p.u_max)
            ret += -(e_p[4] ** 2 + p.alpha * e_v[4] ** 2 + p.beta * u[4] ** 2) * p.reward_scale
            new_acc = [0.0] * n
            for i in range(n):
                if i > 0:
                    e_p[i] += dt * (e_v[i] - h[i] * acc[i])
                    e_v[i] += dt * (acc[i - 1] - acc[i])
                a = acc[i] + dt / tau[i] * (u[i] - acc[i])
                new_acc[i] = min(max(a, p.acc_min), p.acc_max)
            acc = new_acc
        returns[b] = ret
    return time.perf_counter() - t0, returns


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip B = 1e5")
    ap.add_argument("--plain-episodes", type=int, default=50)
    args = ap.parse_args()
    p = params.paper_platoon()
    ctrls = {j: lqr.lqr_controller(p, j, "P4") for j in range(1, p.n_vehicles)}
    gains = [np.zeros(1)] + [ctrls[j].gains for j in range(1, p.n_vehicles)]
    model = leader.GaussianLeader()
    rng = np.random.default_rng(0)
    steps = p.horizon * p.n_vehicles

    inputs = model.sample(rng, args.plain_episodes, p.horizon)
    t_plain, ret_plain = plain(p, gains, inputs)
    _, ret_batched = batched(p, ctrls, inputs)
    np.testing.assert_allclose(ret_batched, ret_plain, rtol=1e-9)  # same maths, same numbers
    plain_rate = args.plain_episodes * steps / t_plain
    sizes = [1, 1_000] if args.quick else [1, 1_000, 100_000]
    print(f"6-vehicle platoon, K = {p.horizon}, clipped LQR(P4) on every follower")
    print(
        f"plain Python loop: {plain_rate:,.0f} vehicle-steps/s "
        f"({args.plain_episodes} episodes in {t_plain:.2f} s)\n"
    )
    print("| B | batched vehicle-steps/s | plain loop vehicle-steps/s | ratio |")
    print("|---:|---:|---:|---:|")
    for b in sizes:
        inputs = model.sample(rng, b, p.horizon)
        repeats = max(1, int(2_000 // b))
        t = min(batched(p, ctrls, inputs)[0] for _ in range(min(repeats, 20)))
        rate = b * steps / t
        print(f"| {b:,} | {rate:,.0f} | {plain_rate:,.0f} | {rate / plain_rate:.1f}x |")


if __name__ == "__main__":
    main()
