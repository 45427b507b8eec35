"""Optimal-control references beyond the paper (docs/references.md).

Modules (import them directly; this package imports nothing on its own):

* :mod:`~v2xplatoon.control.lqr`: the Riccati recursion, clipped finite-horizon LQR
  on the predecessor-follower state, :class:`~v2xplatoon.control.lqr.LinearController`;
* :mod:`~v2xplatoon.control.lqr_full`: exact LQR for full-information SSDPs (P5, P6)
  given linear other followers;
* :mod:`~v2xplatoon.control.optimal_linear`: optimal linear time-varying feedback
  for partial-information SSDPs;
* :mod:`~v2xplatoon.control.mpc`: certainty-equivalent constrained MPC;
* :mod:`~v2xplatoon.control.cacc`: classical CACC and its string stability;
* :mod:`~v2xplatoon.control.string_stability`: H-infinity string stability of a platoon
  of linear controllers;
* :mod:`~v2xplatoon.control.fallback`: fallback to on-board control (ACC, P1) under
  stale V2X messages;
* :mod:`~v2xplatoon.control.linear_platoon`: exact moments and expected returns of a
  platoon of linear controllers;
* :mod:`~v2xplatoon.control.theorems`: numerical checks of Lemmas 1-3;
* :mod:`~v2xplatoon.control.value_of_information`: exact eq38 for linear platoons;
* :mod:`~v2xplatoon.control.registry`: the controllers selectable by name.
"""
