"""Gymnasium environments: one follower of a platoon under an SSDP (paper Sec. IV).

``import v2xplatoon`` registers

* ``v2xplatoon/TwoVehicle-v0`` - :class:`PlatoonEnv` on the two-vehicle scenario, and
* ``v2xplatoon/Platoon-v0`` - :class:`PlatoonEnv` on the paper's 5-follower platoon;

:class:`PlatoonVectorEnv` steps ``B`` episodes of either in one call (one
batched numpy state, as Gymnasium's ``CartPoleVectorEnv``). :class:`SafetyWrapper` and
:class:`SafetyVectorWrapper` put a safety filter (docs/safety.md) between the agent and
either.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from v2xplatoon.control.safety import SafetyFilter, parse_safety
from v2xplatoon.scenarios import make_task
from v2xplatoon.sim import dynamics, rollout
from v2xplatoon.sim.channel import parse_channel
from v2xplatoon.sim.state import SimState

__all__ = [
    "PlatoonEnv",
    "PlatoonVectorEnv",
    "SafetyWrapper",
    "SafetyVectorWrapper",
    "register_envs",
]

Array = NDArray[np.float64]


def _make_task(scenario: str, kwargs: dict[str, Any]) -> Any:
    """The env's task; ``leader_profile=NAME|FILE.csv`` drives the leader on a speed profile
    and sets the episode to its length (docs/driving.md)."""
    if kwargs.get("leader_profile") is not None:
        from v2xplatoon.driving import profile_task

        if kwargs.get("channel") is not None:
            raise ValueError("channel: not available with leader_profile (drive cycles)")
        rest = {k: v for k, v in kwargs.items() if k != "leader_profile"}
        return profile_task(scenario, kwargs["leader_profile"], **rest)[0]
    kwargs = {k: v for k, v in kwargs.items() if k != "leader_profile"}
    if "channel" in kwargs:  # the env's keyword is an edge: text is parsed here, once
        kwargs["channel"] = parse_channel(kwargs["channel"])
    return make_task(scenario, **kwargs)


def _check_action(action: Any, size: int) -> Array:
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != size:
        raise ValueError(f"action: expected {size} value(s), got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action: must be finite [m/s^2], got {a[~np.isfinite(a)][:3]}")
    return a


class _SimView:
    """What a wrapper (e.g. the safety filter's) reads of an env between steps."""

    _state: SimState | None
    _u: Array

    @property
    def state(self) -> SimState | None:
        """The simulator state at decision ``k``, batch-first (1 for the single env,
        ``num_envs`` for the vector env); ``None`` before ``reset``."""
        return self._state

    @property
    def decided(self) -> Array:
        """``(B, N)`` inputs [m/s^2] decided so far at step ``k`` (leader and predecessors;
        0 for the rest)."""
        return self._u


class PlatoonEnv(_SimView, gym.Env[NDArray[np.float64], NDArray[np.float32]]):
    """Longitudinal control of one follower of a platoon (Lei et al., TVT 2022).

    ## Description
    Follower ``vehicle`` keeps a constant time-headway gap ``r + h v`` to its
    predecessor (eq6) while the leader accelerates randomly. The other
    followers run fixed controllers (default: clipped LQR on P4 information).
    Within a step the leader acts first, then followers 1, 2, ... in order, so
    the observation may include the current inputs of predecessors.

    ## Observation space
    ``Box(-inf, inf, (dim,), float64)`` laid out by the SSDP (``v2xplatoon ssdp
    list``): the vehicle's own ``[e_p [m], e_v [m/s], acc [m/s^2]]`` first, then
    its V2X information, e.g. P3 = ``[e_p, e_v, acc, acc_{i-1}, u_{i-1,k}]``.

    ## Action space
    ``Box(u_min, u_max, (1,), float32)``: the control input ``u_i,k`` [m/s^2]
    (default ±2.6). Out-of-range actions are clipped (eq44); non-finite actions
    raise ``ValueError``.

    ## Reward
    ``-(e_p^2 + alpha e_v^2 + beta u^2) * reward_scale`` (eq13, alpha = beta = 0.1,
    scale 5e-3), computed at step ``k`` with the applied input. ``info["reward_terms"]``
    splits it; the episode's sum is the paper's "performance".

    ## Starting state
    The paper's: every follower at ``params.initial_error`` (two-vehicle
    ``[2.5, 2.5, 0]``, platoon ``[1.5, -1, 0]``), leader acceleration 0, 20 m/s.
    ``reset(seed=s)`` draws the whole episode's leader inputs, identical to
    episode 0 of a batched evaluation with seed ``s`` (common random numbers).

    ## Episode end
    ``truncated=True`` after ``K = 100`` decisions; never ``terminated``.
    ``info["collision"]`` flags a gap <= 0 (the paper does not stop episodes).

    ## Arguments
    ``scenario``, ``ssdp``, ``vehicle``, ``params``, ``controllers`` (other
    followers), ``leader_std`` [m/s^2] or ``leader`` (a LeaderModel, e.g. a
    recorded profile), ``leader_profile`` (a drive cycle or manoeuvre name, or a CSV
    of time [s] and speed [m/s]: the episode then lasts the profile, starts in formation at
    its first speed, other followers on stationary LQR(P4); docs/driving.md), or
    ``channel`` (a V2X channel for every vehicle's V2X fields,
    ``"delay=2,loss=0.1,age=on"`` or a ChannelConfig, docs/channel.md; ``age=on``
    appends the age columns). Under a channel ``reset(seed=s)`` also gives the
    channel's draws of test set ``s``; without a seed they come from ``np_random``.
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, scenario: str = "two-vehicle", **kwargs: Any) -> None:
        self.task = _make_task(scenario, kwargs)
        p = self.task.params
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float64)
        self.action_space = spaces.Box(np.float32(p.u_min), np.float32(p.u_max), (1,), np.float32)
        self.k = 0
        self._state: SimState | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        super().reset(seed=seed)
        p = self.task.params
        self._leader_u = self.task.leader.sample(self.np_random, 1, p.horizon)
        self._state = self.task.initial_state(1, self.np_random, seed)
        self.k = 0
        self._state = rollout.with_plan(self._state, self._leader_u, 0, self.task.preview)
        self._u, obs = self.task.observe(self._state, self._leader_u[:, 0], 0)
        return obs[0], {"k": 0}

    def step(self, action: Any) -> tuple[Array, float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("step() called before reset()")
        p, i = self.task.params, self.task.vehicle
        a = _check_action(action, 1)
        state = self._state
        nxt, r, u = self.task.advance(state, self._u, a, self.k)
        gap = dynamics.gaps(nxt.vehicles, p)[0, i - 1]
        terms = {
            name: float(v[0, i]) for name, v in dynamics.reward_terms(state.vehicles, u, p).items()
        }
        self.k += 1
        nxt = rollout.with_plan(nxt, self._leader_u, self.k, self.task.preview)
        self._state = nxt
        truncated = self.k >= p.horizon
        if truncated:
            # no decision follows the last step: predecessors' inputs read as 0
            obs = rollout.observe(nxt, np.zeros_like(u), self.task.ssdp, i)
        else:
            self._u, obs = self.task.observe(nxt, self._leader_u[:, self.k], self.k)
        info = {
            "k": self.k,
            "reward_terms": terms,
            "min_gap": float(dynamics.gaps(nxt.vehicles, p)[0].min()),
            "gap": float(gap),
            "collision": bool((dynamics.gaps(nxt.vehicles, p) <= 0).any()),
        }
        return obs[0], float(r[0]), False, bool(truncated), info


class PlatoonVectorEnv(
    _SimView, VectorEnv[NDArray[np.float64], NDArray[np.float32], NDArray[np.float64]]
):
    """``num_envs`` synchronous episodes of :class:`PlatoonEnv` in one batched state.

    Every episode has the same length, so all truncate together; the next
    ``step`` after truncation resets them (``AutoresetMode.NEXT_STEP``).
    ``reset(seed=s)`` gives episode ``b`` the same leader inputs as episode
    ``b`` of a batched evaluation with seed ``s``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(self, num_envs: int, scenario: str = "two-vehicle", **kwargs: Any) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: must be >= 1, got {num_envs}")
        self.num_envs = num_envs
        self.task = _make_task(scenario, kwargs)
        p = self.task.params
        self.single_observation_space = spaces.Box(
            -np.inf, np.inf, (self.task.obs_dim,), np.float64
        )
        self.single_action_space = spaces.Box(
            np.float32(p.u_min), np.float32(p.u_max), (1,), np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rng = np.random.default_rng()
        self._needs_reset = True
        self.k = 0
        self._state: SimState | None = None

    @property
    def needs_reset(self) -> bool:
        """Whether the next ``step`` resets the episodes (after truncation)."""
        return self._needs_reset

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        p = self.task.params
        self._leader_u = self.task.leader.sample(self._rng, self.num_envs, p.horizon)
        self._state = self.task.initial_state(self.num_envs, self._rng, seed)
        self.k = 0
        self._needs_reset = False
        self._state = rollout.with_plan(self._state, self._leader_u, 0, self.task.preview)
        self._u, obs = self.task.observe(self._state, self._leader_u[:, 0], 0)
        return obs, {"k": np.zeros(self.num_envs, dtype=np.int64)}

    def step(  # type: ignore[override]
        self, actions: Any
    ) -> tuple[Array, Array, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        n = self.num_envs
        if self._needs_reset:
            obs, info = self.reset()
            zeros = np.zeros(n, dtype=np.bool_)
            return obs, np.zeros(n), zeros, zeros, info
        p, i = self.task.params, self.task.vehicle
        a = _check_action(actions, n)
        nxt, r, u = self.task.advance(self._state, self._u, a, self.k)
        self.k += 1
        nxt = rollout.with_plan(nxt, self._leader_u, self.k, self.task.preview)
        self._state = nxt
        truncated = self.k >= p.horizon
        if truncated:
            obs = rollout.observe(nxt, np.zeros_like(u), self.task.ssdp, i)
            self._needs_reset = True
        else:
            self._u, obs = self.task.observe(nxt, self._leader_u[:, self.k], self.k)
        gaps = dynamics.gaps(nxt.vehicles, p)
        info = {
            "k": np.full(n, self.k),
            "min_gap": gaps.min(axis=1),
            "collision": (gaps <= 0).any(axis=1),
        }
        return (obs, r, np.zeros(n, dtype=np.bool_), np.full(n, truncated), info)


def _filtered(
    safety: SafetyFilter, state: SimState, k: int, task: Any, action: Array, leader_u: Array
) -> tuple[Array, Array]:
    """``(applied, requested)`` actions ``(B,)`` of the task's vehicle: the request clipped
    to the input bounds (eq44), capped by ``safety`` at step ``k`` (``leader_u (B,)``: the
    leader's input of the step)."""
    p = task.params
    asked = dynamics.clip_input(action, p)
    cap = safety.bounds(state, k, p, leader_u)[:, task.vehicle]
    return dynamics.clip_input(np.minimum(asked, cap), p), asked


def _with_memory(state: SimState, memory: Array | None) -> SimState:
    """``state`` carrying a wrapper's filter memory (``SimState.safety_memory``)."""
    return state if memory is None else state._replace(safety_memory=memory)


def _as_filter(safety: SafetyFilter | str) -> SafetyFilter:
    out = parse_safety(safety) if isinstance(safety, str) else safety
    if out is None:
        raise ValueError("safety: needs a filter (e.g. 'cbf'), got none")
    return out


class SafetyWrapper(gym.Wrapper[NDArray[np.float64], NDArray[np.float32], Any, Any]):
    """A safety filter between the agent and a :class:`PlatoonEnv` (docs/safety.md §5).

    The agent's action is replaced by ``clip(min(action, u_safe))`` before the env steps;
    the other followers are not filtered. ``info["safety"]`` holds the ``requested`` and
    ``applied`` inputs [m/s^2] and their difference ``intervention`` (>= 0), and
    ``info["interventions"]`` the number of steps the filter acted on in this episode. The
    learner stays model-free: it sees the observation, the executed action (in
    ``info``) and the reward only.

    ``safety``: a :class:`~v2xplatoon.control.safety.SafetyFilter` or ``--safety`` text
    (``"cbf"``, ``"cbf:margin=1"``).
    """

    def __init__(self, env: gym.Env[Any, Any], safety: SafetyFilter | str = "cbf") -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, PlatoonEnv):
            raise TypeError(f"env: needs a PlatoonEnv, got {type(env.unwrapped).__name__}")
        self.safety = _as_filter(safety)
        self.interventions = 0
        self._memory: Array | None = None  # the latched filter's, docs/safety.md §2.4

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.interventions = 0
        self._memory = None
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        base = self.env.unwrapped
        assert isinstance(base, PlatoonEnv)
        if base.state is None:
            raise RuntimeError("step() called before reset()")
        a = _check_action(action, 1)
        lead = base.decided[:, 0]
        state = _with_memory(base.state, self._memory)
        applied, asked = _filtered(self.safety, state, base.k, base.task, a, lead)
        self._memory = self.safety.remember(state, base.k, base.task.params)
        obs, r, term, trunc, info = self.env.step(applied.astype(np.float32))
        cut = float(asked[0] - applied[0])
        self.interventions += int(cut > 0)
        info["safety"] = {
            "requested": float(asked[0]),
            "applied": float(applied[0]),
            "intervention": cut,
        }
        info["interventions"] = self.interventions
        return obs, r, term, trunc, info


class SafetyVectorWrapper(gym.vector.VectorWrapper):
    """:class:`SafetyWrapper` for a :class:`PlatoonVectorEnv`: ``info["safety"]`` holds the
    ``(num_envs,)`` arrays ``requested``, ``applied`` and ``intervention``."""

    def __init__(self, env: VectorEnv[Any, Any, Any], safety: SafetyFilter | str = "cbf") -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, PlatoonVectorEnv):
            raise TypeError(f"env: needs a PlatoonVectorEnv, got {type(env.unwrapped).__name__}")
        self.safety = _as_filter(safety)
        self._memory: Array | None = None  # the latched filter's, docs/safety.md §2.4

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._memory = None
        return self.env.reset(**kwargs)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        base = self.env.unwrapped
        assert isinstance(base, PlatoonVectorEnv)
        if base.needs_reset or base.state is None:
            self._memory = None  # the step resets the episodes
            return self.env.step(actions)
        a = _check_action(actions, base.num_envs)
        lead = base.decided[:, 0]
        state = _with_memory(base.state, self._memory)
        applied, asked = _filtered(self.safety, state, base.k, base.task, a, lead)
        self._memory = self.safety.remember(state, base.k, base.task.params)
        obs, r, term, trunc, info = self.env.step(applied)
        info["safety"] = {"requested": asked, "applied": applied, "intervention": asked - applied}
        return obs, r, term, trunc, info


def register_envs() -> None:
    """Register the Gymnasium ids (idempotent; called on ``import v2xplatoon``)."""
    for env_id, scenario in (
        ("v2xplatoon/TwoVehicle-v0", "two-vehicle"),
        ("v2xplatoon/Platoon-v0", "platoon"),
    ):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="v2xplatoon.envs:PlatoonEnv",
                kwargs={"scenario": scenario},
                vector_entry_point="v2xplatoon.envs:PlatoonVectorEnv",
            )
