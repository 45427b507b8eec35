"""The two evaluation seeds: validation (every choice) and test (every published table).

Every choice of the project (presets, start-state boxes, k*, probes, ablations, the
selection of a run) is judged on episodes drawn with :data:`VALIDATION_SEED`. The
published tables are evaluated on :data:`TEST_SEED`, which no choice has seen; studies
must not use it (docs/experiments.md, "Validation and test").
"""

from __future__ import annotations

__all__ = ["VALIDATION_SEED", "TEST_SEED"]

VALIDATION_SEED = 2022
"""Seed of the validation episodes. Every result up to version 0.1 was judged on it, so it
is the validation set by construction; the default ``eval_seed`` of a train config."""

TEST_SEED = 918_273
"""Seed of the test episodes of the published tables (``reproduce``); chosen once, before
any result was evaluated on it, and never used to choose anything."""
