"""Gymnasium conformance and consistency with the batched core."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import v2xplatoon  # noqa: F401  (registers the ids)
from v2xplatoon.control import lqr
from v2xplatoon.envs import PlatoonEnv, PlatoonVectorEnv
from v2xplatoon.sim import evaluation, leader, params


@pytest.mark.parametrize(
    "env_id,kwargs,dim",
    [
        ("v2xplatoon/TwoVehicle-v0", {}, 5),  # P3 by default
        ("v2xplatoon/TwoVehicle-v0", {"ssdp": "P1"}, 3),
        ("v2xplatoon/Platoon-v0", {}, 5),  # vehicle 4 on P4 by default
        ("v2xplatoon/Platoon-v0", {"ssdp": "P6"}, 20),
    ],
)
def test_check_env(env_id, kwargs, dim):
    env = gym.make(env_id, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (dim,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (dim,)


def test_episode_length_spaces_and_truncation():
    env = gym.make("v2xplatoon/Platoon-v0", ssdp="TPLF")
    obs, info = env.reset(seed=1)
    assert obs.shape == (11,) and info["k"] == 0
    assert env.action_space.low[0] == pytest.approx(-2.6)
    steps, truncated, terminated = 0, False, False
    while not (truncated or terminated):
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert sum(info["reward_terms"].values()) == pytest.approx(r)
    assert steps == 100 and truncated and not terminated


def test_env_with_lqr_equals_batched_evaluation_episode0():
    p = params.two_vehicle()
    ctrl = lqr.lqr_controller(p, 1, "P3")
    env = PlatoonEnv("two-vehicle", ssdp="P3")
    obs, _ = env.reset(seed=5)
    total, done, k = 0.0, False, 0
    while not done:
        obs, r, _, done, _ = env.step(ctrl.act(obs[None], k))
        total += r
        k += 1
    res = evaluation.evaluate(p, {1: ctrl}, 1, leader.make_leader(p, 1.0), 3, seed=5)
    assert total == pytest.approx(res.returns[0], rel=1e-12)


def test_vector_env_matches_batched_rollout_and_autoresets():
    p = params.paper_platoon()
    venv = gym.make_vec(
        "v2xplatoon/Platoon-v0", num_envs=6, vectorization_mode="vector_entry_point", ssdp="P4"
    )
    ctrl = lqr.lqr_controller(p, 4, "P4")
    obs, _ = venv.reset(seed=3)
    total = np.zeros(6)
    for k in range(100):
        obs, r, term, trunc, _ = venv.step(ctrl.act(obs, k)[:, None])
        total += r
    assert trunc.all() and not term.any()
    ctrls = {j: lqr.lqr_controller(p, j, "P4") for j in range(1, 6)}
    res = evaluation.evaluate(p, ctrls, 4, leader.make_leader(p, 1.0), 6, seed=3)
    np.testing.assert_allclose(total, res.returns, rtol=1e-12)
    obs, r, _, trunc, _ = venv.step(np.zeros((6, 1)))  # NEXT_STEP autoreset
    assert not trunc.any() and np.all(r == 0)


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="vehicle"):
        PlatoonEnv("platoon", vehicle=6)
    with pytest.raises(ValueError, match="vehicle >= 2"):
        PlatoonEnv("platoon", vehicle=1, ssdp="TPF")
    with pytest.raises(ValueError, match="unknown SSDP"):
        PlatoonEnv("two-vehicle", ssdp="P7")
    with pytest.raises(ValueError, match="scenario"):
        PlatoonEnv("highway")
    with pytest.raises(ValueError, match="leader_std"):
        PlatoonEnv("two-vehicle", leader_std=-1.0)
    env = PlatoonEnv("two-vehicle")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="num_envs"):
        PlatoonVectorEnv(0)
