"""Presets of the reproductions: ``smoke`` (tests, <= 2 min), ``quick`` (a laptop), ``paper``.

A preset is data: the shared :class:`~v2xplatoon.runs.spec.TrainSpec` fields and the
grouping of members into jobs (each job trains one ensemble). The grouping is
part of the preset, not of the backend, so every backend writes the same files.
``paper`` is faithful to docs/fhddpg.md (Table 2 hyper-parameters, E = 5000, replay,
OU noise, no weight transfer); ``quick`` departs from it where the README says.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from v2xplatoon.fhddpg.config import CONFIG_PRESETS
from v2xplatoon.seeds import TEST_SEED

__all__ = [
    "PRESETS",
    "QUICK_DDPG",
    "preset",
    "without_unset",
]

SEEDS = [0, 1, 2, 3, 4]

_SMOKE_FH = {
    **CONFIG_PRESETS["smoke"],
    "episodes_per_step": 30,
    "actor_hidden": [32, 32],
    "critic_hidden": [32, 32],
    "lr_critic": 1e-3,
}
_QUICK_FH = {**CONFIG_PRESETS["quick"], "eval_every": 50}
# two-vehicle: sweep the predecessor's acc over +-1 m/s^2 (about 3 std of what it reaches on
# test episodes, 0.35 m/s^2) instead of +-2.6; measured: P1 2.96 -> 1.82 % below LQR (P3);
# paired actions as in the platoon preset (P1, P2, P3 1.75, 2.30, 2.62 -> 1.54, 1.68, 2.35 %);
# with them batches of 64 instead of 128 (32 start states, two actions each): on an AVX2 CPU
# over seeds 0-9 2.23, 1.83, 1.88 -> 1.64, 1.83, 2.15 % (every paired interval containing 0)
# in 0.62x the FH-DDPG time side by side; and E = 250 instead of 500: over seeds 0-9
# 1.64, 1.83, 2.15 -> 1.99, 2.03, 2.11 % (every paired interval containing 0) in 0.52x the
# FH-DDPG time side by side (README "Two-vehicle")
_QUICK_FH_2V = {
    **_QUICK_FH,
    "box": {"other_acc": [-1.0, 1.0]},
    "paired_actions": True,
    "batch_size": 64,
    "episodes_per_step": 250,
}
QUICK_DDPG: dict[str, Any] = {
    "episodes": 495,
    "actor_hidden": [64, 64],
    "critic_hidden": [64, 64],
    "lr_actor": 1e-4,
    "lr_critic": 1e-3,
}
"""The ``quick`` DDPG baseline as the drive cycles train it: the number of updates of the
two-vehicle FH-DDPG ensemble with ``E = 500`` (99 steps x 500 = 495 episodes of 100 steps)."""

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "two-vehicle": {
        "smoke": {
            "spec": {
                "scenario": "two-vehicle",
                "eval_seed": TEST_SEED,
                "params": {"horizon": 20},
                "eval_episodes": 20,
                "convergence_episodes": 5,
                "curve_steps": [5],
                "fhddpg": _SMOKE_FH,
            },
            "groups": [{"ssdps": ["P1", "P2", "P3"], "seeds": SEEDS}],
            "ddpg": {
                "ssdps": ["P3"],
                "seeds": [0, 1],
                "config": {
                    "episodes": 4,
                    "actor_hidden": [16, 16],
                    "critic_hidden": [16, 16],
                    "batch_size": 16,
                    "learning_starts": 16,
                },
            },
        },
        "quick": {
            # learning curves of three steps whose actions are not saturated, unlike step 0's
            # (docs/fhddpg.md §11)
            "spec": {
                "scenario": "two-vehicle",
                "eval_seed": TEST_SEED,
                "curve_steps": [10, 50, 90],
                "fhddpg": _QUICK_FH_2V,
            },
            "groups": [{"ssdps": ["P1", "P2", "P3"], "seeds": SEEDS}],
            # the same number of updates as FH-DDPG's 99 steps x E = 250
            "ddpg": {"ssdps": ["P3"], "seeds": SEEDS, "config": {**QUICK_DDPG, "episodes": 248}},
        },
        "paper": {
            "spec": {"scenario": "two-vehicle", "eval_seed": TEST_SEED, "fhddpg": {}},
            "groups": [
                {"ssdps": [s], "seeds": [seed]} for s in ("P1", "P2", "P3") for seed in SEEDS
            ],
        },
    },
    "platoon": {
        "smoke": {
            "spec": {
                "eval_seed": TEST_SEED,
                "seeds": [0, 1],
                "params": {"horizon": 10},
                "eval_episodes": 10,
                "convergence_episodes": 3,
                "fhddpg": {
                    **_SMOKE_FH,
                    "episodes_per_step": 10,
                    "eval_every": 5,
                    "target_norm": "std",
                    "target_norm_samples": 64,
                    "start_states": "rollout",
                    "rollout_widen": 1.5,
                    "rollout_others": "joint",
                    "rollout_others_widen": 1.5,
                    "rollout_episodes": 16,
                    "paired_actions": True,
                },
            },
        },
        "quick": {
            # pass 1 sweeps a box around the paper's initial errors; pass 2 draws start
            # states from the member's own pass-1 roll-outs (widened 1.5x); in both passes
            # the other vehicles' states are copied together from recorded roll-outs (their
            # deviations from each step's mean widened 1.5x), and
            # every step's critic regresses targets normalised by their own mean and std
            # (docs/fhddpg.md §14; the README's ablation measures each piece); pass 2's box is
            # centred per step and the critics are 128-128 (measured on vehicle 1 behind the
            # leader: 6.9 % -> 1.6 % below clipped LQR(P4), studies/platoon-probes);
            # batches of 64 with E = 400 in pass 2 (300 in pass 1) instead of 128 at 300:
            # the same probes, and the README's platoon section for the whole table; the
            # roll-outs before pass 1 drive the controlled vehicle with uniform inputs, so
            # that the follower behind it, which P6 observes, moves as it does behind a
            # vehicle that acts (P6 1.67 % -> 0.91 % below its optimum, the same probes); every
            # minibatch pairs its start states, two actions on the same leader inputs, and the
            # critic weights the pairs' differences (vehicle 1 behind the leader: 2.35 % ->
            # 1.58 % below clipped LQR(P4) over seeds 0-9, the same probes)
            "spec": {
                "eval_seed": TEST_SEED,
                "seeds": SEEDS,
                "fhddpg": {
                    **_QUICK_FH,
                    "critic_hidden": [128, 128],
                    "batch_size": 64,
                    "episodes_per_step": 300,
                    "rollout_pass_episodes": 400,
                    "target_norm": "std",
                    "start_states": "rollout",
                    "rollout_widen": 1.5,
                    "rollout_centre": "step",
                    "rollout_others": "joint",
                    "rollout_others_widen": 1.5,
                    "rollout_prepass": "uniform",
                    "paired_actions": True,
                    "compile": "auto",  # the ensembles of 15+ members (speed only)
                    "box": {
                        "spacing_error": [-2.0, 2.0],
                        "speed_error": [-1.5, 1.5],
                        "other_acc": [-1.5, 1.5],
                    },
                },
            },
        },
        "paper": {"spec": {"eval_seed": TEST_SEED, "seeds": SEEDS, "fhddpg": {}}},
    },
}


def preset(scenario: str, name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A deep copy of preset ``name`` of ``scenario`` with FHDDPGConfig ``overrides``.

    An override of ``None`` removes the preset's value (the field's default then applies,
    and the spec does not name it). ``ValueError`` lists the preset names; unknown
    override keys are rejected when the run's spec is built.
    """
    if scenario not in PRESETS:
        raise ValueError(f"scenario: no presets for {scenario!r}; available: {sorted(PRESETS)}")
    if name not in PRESETS[scenario]:
        raise ValueError(f"preset: unknown preset {name!r}; available: {sorted(PRESETS[scenario])}")
    out = copy.deepcopy(PRESETS[scenario][name])
    if overrides:
        out["spec"]["fhddpg"] = without_unset({**out["spec"].get("fhddpg", {}), **overrides})
    return out


def without_unset(fields: Mapping[str, Any]) -> dict[str, Any]:
    """``fields`` without the ones set to ``None`` (left to their defaults)."""
    return {k: v for k, v in fields.items() if v is not None}
