r"""Value of V2X information per time step (paper Sec. V, eq38, Fig 7).

For vehicle ``i`` and SSDPs ``Pm`` with V2X information ``I_m ⊆ I_n`` (of
``Pn``, by default P5), eq38 at step ``k`` is

.. math:: I\bigl(u_{i-1,k+1};\ I_{n,k} \setminus I_{m,k} \mid I_{m,k}\bigr),

estimated from Monte-Carlo test episodes in which the predecessors run their
(trained) policies. The V2X information excludes vehicle ``i``'s own state,
which is why only predecessors need to be simulated.

Rows are the steps ``k = 1..K-2`` (information at ``k``, target
``u_{i-1,k+1}``): at ``k = 0`` every episode starts from the same state, so the
information is a function of the leader's first input alone, and
``u_{i-1,K-1}`` is 0 by construction for finite-horizon policies (myopic last
step), so ``k = K-2`` has a constant target. Each value comes with the same
estimate on shuffled data (``y``'s rows permuted), the estimator's bias floor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.analysis.cmi import conditional_mutual_information, shuffle_baseline
from v2xplatoon.sim.evaluation import evaluate
from v2xplatoon.sim.leader import LeaderModel
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import SSDP, get_ssdp

__all__ = ["VoISamples", "record_samples", "info_columns", "value_of_information", "VoIResult"]

Array = NDArray[np.float64]
DEFAULT_PM = ("P4", "PF2", "PLF", "TPF", "TPLF")


@dataclass(frozen=True)
class VoISamples:
    """Recorded ``{S^P1_j, u_j}_{j<i}`` and predecessor inputs of Monte-Carlo episodes."""

    vehicle: int
    n_vehicles: int
    quantities: dict[str, Array]
    """``e_p, e_v, acc, u``: each ``(K, B, N)`` (steps 0..K-1)."""

    def column(self, k: int, j: int, q: str) -> Array:
        """``(B,)`` values of quantity ``q`` of vehicle ``j`` at step ``k``."""
        return self.quantities[q][k, :, j]

    @property
    def horizon(self) -> int:
        """Number of recorded steps K."""
        return int(self.quantities["u"].shape[0])


def record_samples(
    params: PlatoonParams,
    controllers: Mapping[int, Controller],
    vehicle: int,
    leader: LeaderModel,
    episodes: int = 200,
    seed: int = 0,
) -> VoISamples:
    """Run ``episodes`` test episodes with ``controllers`` for at least followers ``1..i-1``.

    Followers ``>= vehicle`` that are missing run clipped LQR on P4 (they do not
    influence the predecessors, so they do not affect the analysis).
    """
    from v2xplatoon.control.lqr import default_controllers

    missing = [j for j in range(1, vehicle) if j not in controllers]
    if missing:
        raise ValueError(
            f"value of information for vehicle {vehicle}: needs trained controllers for "
            f"predecessors {missing}"
        )
    full = {**default_controllers(params), **controllers}
    traj = evaluate(params, full, vehicle, leader, episodes, seed).trajectory
    k = params.horizon
    q = {
        "e_p": traj.spacing_error[:k],
        "e_v": traj.speed_error[:k],
        "acc": traj.acc[:k],
        "u": traj.inputs,
    }
    return VoISamples(vehicle, params.n_vehicles, q)


def info_columns(ssdp: SSDP | str, vehicle: int, n_vehicles: int) -> list[tuple[int, str]]:
    """V2X information ``I`` of an SSDP: its columns without the vehicle's own state."""
    cols = get_ssdp(ssdp).columns(vehicle, n_vehicles)
    own = {(vehicle, "e_p"), (vehicle, "e_v"), (vehicle, "acc")}
    return [c for c in cols if c not in own]


@dataclass(frozen=True)
class VoIResult:
    """eq38 per step for each ``Pm`` against ``Pn`` with one estimator."""

    method: str
    pn: str
    steps: Array
    """``(S,)`` step indices k."""
    values: dict[str, Array]
    """Pm -> ``(S,)`` estimates [nats] (``inf`` where the target is a function of I_n)."""
    shuffled: dict[str, Array]
    """Pm -> ``(S,)`` the same estimate on shuffled y (bias floor)."""

    def rows(self) -> list[dict[str, Any]]:
        """Long-format rows ``{method, pm, pn, k, value, shuffled}`` for CSV."""
        return [
            {
                "method": self.method,
                "pm": pm,
                "pn": self.pn,
                "k": int(k),
                "value": float(v),
                "shuffled": float(s),
            }
            for pm in self.values
            for k, v, s in zip(self.steps, self.values[pm], self.shuffled[pm], strict=True)
        ]


def value_of_information(
    samples: VoISamples,
    pms: Sequence[str] = DEFAULT_PM,
    pn: str = "P5",
    method: str = "gaussian",
    shuffles: int = 5,
    seed: int = 0,
    steps: Sequence[int] | None = None,
    **options: Any,
) -> VoIResult:
    """Estimate eq38 for every ``Pm`` in ``pms`` against ``pn`` at each step.

    ``I_m`` must be a subset of ``I_n``; otherwise a ``ValueError`` says which
    columns are missing.
    """
    i, n = samples.vehicle, samples.n_vehicles
    cols_n = info_columns(pn, i, n)
    ks = np.arange(1, samples.horizon - 2) if steps is None else np.asarray(steps)
    values: dict[str, Array] = {}
    shuffled: dict[str, Array] = {}
    rng = np.random.default_rng(seed)
    for pm in pms:
        cols_m = info_columns(pm, i, n)
        extra = [c for c in cols_m if c not in cols_n]
        if extra:
            raise ValueError(f"value of information: {pm}'s information {extra} is not in {pn}")
        cols_y = [c for c in cols_n if c not in cols_m]
        vals, nulls = np.empty(len(ks)), np.empty(len(ks))
        for s, k in enumerate(ks):
            x = samples.column(int(k) + 1, i - 1, "u")
            if np.ptp(x) == 0 or not cols_y:
                vals[s] = nulls[s] = 0.0  # constant target or nothing added: no information
                continue
            z = np.stack([samples.column(int(k), j, q) for j, q in cols_m], axis=1)
            y = np.stack([samples.column(int(k), j, q) for j, q in cols_y], axis=1)
            vals[s] = conditional_mutual_information(x, y, z, method=method, **options).value
            nulls[s] = shuffle_baseline(x, y, z, method, repeats=shuffles, rng=rng, **options)
        values[pm], shuffled[pm] = vals, nulls
    return VoIResult(method, pn, ks.astype(np.float64), values, shuffled)
