"""Optimal-control references (SPEC §6, issue 5): exact linear-platoon analysis, LQR for
full-information SSDPs, optimal linear feedback, MPC, CACC, lemma checks and exact eq38.

Importing this package registers the controllers ``lqr-full``, ``optimal-linear``,
``mpc``, ``cacc`` and ``cacc-plf`` in :data:`v2xplatoon.control.registry.CONTROLLERS`.
"""

from v2xplatoon.control import (
    cacc,
    linear_platoon,
    lqr_full,
    mpc,
    optimal_linear,
    theorems,
    value_of_information,
)
from v2xplatoon.control.cacc import (
    CACCGains,
    cacc_controller,
    closed_loop_poles,
    string_stability_peak,
    string_stability_tf,
)
from v2xplatoon.control.linear_platoon import (
    ClosedLoop,
    Moments,
    closed_loop,
    expected_returns,
    expected_rewards,
    leader_moments,
    propagate,
)
from v2xplatoon.control.lqr_full import lqr_full_controller, lqr_full_gains, riccati_tv
from v2xplatoon.control.mpc import MPCController, mpc_controller
from v2xplatoon.control.optimal_linear import optimal_linear_controller, optimal_linear_gains
from v2xplatoon.control.theorems import (
    TheoremResult,
    check_theorems,
    reference_controller,
    reference_gap,
    reference_returns,
)
from v2xplatoon.control.value_of_information import exact_value_of_information

__all__ = [
    "CACCGains",
    "ClosedLoop",
    "MPCController",
    "Moments",
    "TheoremResult",
    "cacc",
    "cacc_controller",
    "check_theorems",
    "closed_loop",
    "closed_loop_poles",
    "exact_value_of_information",
    "expected_returns",
    "expected_rewards",
    "leader_moments",
    "linear_platoon",
    "lqr_full",
    "lqr_full_controller",
    "lqr_full_gains",
    "mpc",
    "mpc_controller",
    "optimal_linear",
    "optimal_linear_controller",
    "optimal_linear_gains",
    "propagate",
    "reference_controller",
    "reference_gap",
    "reference_returns",
    "riccati_tv",
    "string_stability_peak",
    "string_stability_tf",
    "theorems",
    "value_of_information",
]
