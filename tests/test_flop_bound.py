"""benchmarks/flop_bound.py counts the updates and target rows a run really executes."""

import importlib
import sys
from pathlib import Path

import pytest

from v2xplatoon.fhddpg.update import EnsembleUpdate
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.runs.train import ddpg_job, train_ddpg_run, train_job, train_run

BENCH = Path(__file__).parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))  # flop_bound imports its neighbours as the scripts do
bound = importlib.import_module("flop_bound")


@pytest.fixture
def counted(monkeypatch):
    """Counts of :meth:`EnsembleUpdate.update` calls and of ``target_value`` rows per member."""
    seen = {"updates": 0, "rows": 0}
    update, target_value = EnsembleUpdate.update, EnsembleUpdate.target_value

    def count_update(self, obs, action, target):
        seen["updates"] += 1
        return update(self, obs, action, target)

    def count_rows(self, next_obs):
        seen["rows"] += next_obs.shape[1]
        return target_value(self, next_obs)

    monkeypatch.setattr(EnsembleUpdate, "update", count_update)
    monkeypatch.setattr(EnsembleUpdate, "target_value", count_rows)
    return seen


def _spec(**fhddpg) -> TrainSpec:
    return TrainSpec.from_dict(
        {
            "scenario": "platoon",
            "vehicle": 2,
            "ssdps": ["P4", "P5"],
            "seeds": [0],
            "params": {"horizon": 6},
            "eval_episodes": 2,
            "convergence_episodes": 1,
            "fhddpg": {
                "actor_hidden": [8, 8],
                "critic_hidden": [8, 8],
                "batch_size": 8,
                "episodes_per_step": 3,
                **fhddpg,
            },
        }
    )


@pytest.mark.parametrize(
    "fhddpg",
    [
        {"sampling": "fresh", "target_norm": "std", "target_norm_samples": 16},
        {
            "sampling": "fresh",
            "start_states": "rollout",
            "rollout_pass_episodes": 5,
            "rollout_episodes": 4,
            "last_step_episodes": 2,
            "paired_actions": True,
        },
        {"sampling": "replay", "buffer_size": 16, "weight_transfer": False},
    ],
)
def test_counts_match_a_real_run(tmp_path, counted, fhddpg):
    job = train_job("run", _spec(**fhddpg), tmp_path / "run")
    work = bound.job_work(job)
    train_run(job.spec, job.out_dir)
    assert counted["updates"] == work.updates
    assert counted["rows"] == work.target_rows
    assert work.shape.members == 2 and work.shape.width == max(
        TrainSpec.from_dict(job.spec).task(s, 0, check_others=False).obs_dim for s in ("P4", "P5")
    )


def test_ddpg_counts_match_a_real_run(tmp_path, counted):
    cfg = {"episodes": 2, "actor_hidden": [8], "critic_hidden": [8], "batch_size": 4}
    job = ddpg_job("ddpg", _spec(), {**cfg, "learning_starts": 5}, tmp_path / "ddpg")
    work = bound.job_work(job)
    train_ddpg_run(job.spec, job.out_dir)
    assert counted["updates"] == work.updates == 2 * 6 - 5 + 1
    assert counted["rows"] >= work.target_rows  # the evaluation's critic values come on top


def test_flops_are_counted_and_timed(tmp_path):
    shape = bound.Shape(2, 5, (8,), (8, 8), 4, True, False)
    rates = bound.measure(shape, 0.01)
    # one target row per member: actor 5x8, critic 5x8 + 9x8 matmuls (the 1-unit output
    # layers are a mul-sum, no matmul kernel)
    assert rates.row_flops == 2 * 2 * (5 * 8 + 5 * 8 + 9 * 8)
    # per member and row: critic step forward 40 + 72, weight gradients 40 + 72 + 8 (the
    # output's h^T d is a bmm), layer 1's input gradient 64; actor step: actor forward 40,
    # critic forward 40 + 72, the action's row of W_1 8, actor weight gradients 8 + 40
    critic, actor = 112 + 120 + 64, 40 + 112 + 8 + 48
    assert rates.update_flops == 2 * 2 * 4 * (critic + actor)
    assert rates.update_s > 0 and rates.row_s > 0


def test_adaptive_counts_match_a_real_run(tmp_path, monkeypatch):
    """With ``budget="adaptive"`` the work is each member's own updates and target rows (in
    whole-ensemble units), read from the run's ``metrics.csv``."""
    seen = {"updates": 0, "rows": 0}
    update, target_value = EnsembleUpdate.update, EnsembleUpdate.target_value

    def count_update(self, obs, action, target):
        seen["updates"] += obs.shape[0]  # member-updates
        return update(self, obs, action, target)

    def count_rows(self, next_obs):
        seen["rows"] += next_obs.shape[0] * next_obs.shape[1]  # member-rows
        return target_value(self, next_obs)

    monkeypatch.setattr(EnsembleUpdate, "update", count_update)
    monkeypatch.setattr(EnsembleUpdate, "target_value", count_rows)
    adaptive = {
        "sampling": "fresh",
        "exploration": "uniform",
        "episodes_per_step": 30,
        "budget": "adaptive",
        "budget_min_updates": 5,
        "budget_check_every": 5,
        "budget_probe_size": 8,
        "budget_td_tol": 0.5,
        "budget_action_tol": 0.05,
    }
    job = train_job("run", _spec(**adaptive), tmp_path / "run")
    bound_before = bound.job_work(job)  # not trained yet: every member at E (an upper bound)
    assert bound_before.updates == 30 * 5
    train_run(job.spec, job.out_dir)
    work = bound.job_work(job)
    assert seen["updates"] == round(work.updates * 2) < 2 * 30 * 5
    assert seen["rows"] == round(work.target_rows * 2)
    assert work.check_rows > 0
