"""Typed, frozen, validated FH-DDPG configuration (docs/fhddpg.md; paper Table 2).

Defaults are the paper's Table 2 hyper-parameters with ``E = 5000`` episodes
per step (Liu2022), i.e. the ``paper`` setting of docs/fhddpg.md. Options beyond
the paper (``sampling="fresh"``, ``exploration="uniform"``, schedules, weight
transfer, input scaling, target normalisation, roll-out start states) are off by
default and say so in their docstrings.
Seeds are not part of the config: each ensemble member carries its own.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from v2xplatoon.sim.params import reject_unknown_keys
from v2xplatoon.sim.task import StartBox

__all__ = [
    "FHDDPGConfig",
    "CONFIG_PRESETS",
    "COMPILE_MIN_MEMBERS",
    "CHOICES",
    "preset",
    "box_from_dict",
    "box_to_dict",
]

COMPILE_MIN_MEMBERS = 15
"""Smallest ensemble that ``compile="auto"`` compiles (measured: below it the compile
time outweighs the gain over a quick run)."""

ACTIVATIONS = ("relu", "elu", "tanh")
"""Hidden-layer activations of the critics: ``relu`` (Table 2; the actors' only one) and
the smooth ``elu`` (``z`` for ``z > 0``, ``exp(z) - 1`` else) and ``tanh``, whose ``Q`` has an
action gradient continuous in the action (docs/fhddpg.md §14)."""

CHOICES: dict[str, tuple[str, ...]] = {
    "sampling": ("replay", "fresh"),
    "exploration": ("ou", "uniform"),
    "lr_schedule": ("constant", "cosine"),
    "device": ("cpu", "cuda"),
    "dtype": ("float32", "bfloat16"),
    "target_norm": ("none", "std"),
    "start_states": ("box", "rollout"),
    "rollout_centre": ("pooled", "step"),
    "rollout_others": ("box", "joint"),
    "rollout_prepass": ("zero", "uniform"),
    "rollout_leader": ("fresh", "joint"),
    "rollout_own_log": ("rollout", "box"),
    "rollout_init": ("transfer", "pass1"),
    "critic_form": ("mlp", "quadratic"),
    "critic_activation": ACTIVATIONS,
    "compile": ("off", "on", "auto"),
    "budget": ("fixed", "adaptive"),
    "budget_criterion": ("td", "actions", "both"),
}
"""The allowed values of every FHDDPGConfig field that takes one of a few names."""


@dataclass(frozen=True)
class FHDDPGConfig:
    """Hyper-parameters of one FH-DDPG run (shared by every member of an ensemble)."""

    episodes_per_step: int = 5000
    """DDPG-FT episodes E per decision step; one episode = one transition + one update
    (Liu2022: 5000). >= 1."""
    actor_hidden: tuple[int, ...] = (400, 300, 100)
    """Hidden layer widths of every actor mu_k, relu (Table 2). Each >= 1."""
    critic_hidden: tuple[int, ...] = (400, 300, 100)
    """Hidden layer widths of every critic Q_k, relu; the 1-d action joins at the
    second hidden layer (Table 2). Each >= 1."""
    lr_actor: float = 1e-5
    """Adam learning rate of the actors (Table 2). > 0."""
    lr_critic: float = 1e-4
    """Adam learning rate of the critics (Table 2). > 0."""
    batch_size: int = 128
    """Minibatch size of every update (Table 2). >= 1."""
    buffer_size: int = 20000
    """Replay buffer capacity per step; the oldest transition is dropped when full
    (Table 2). Only used with ``sampling="replay"``. >= 1."""
    ou_theta: float = 0.15
    """Mean reversion of the Ornstein-Uhlenbeck exploration noise (Table 2). In [0, 1]."""
    ou_sigma: float = 0.5
    """Scale of the Ornstein-Uhlenbeck exploration noise [m/s^2] (Table 2). >= 0."""
    sampling: str = "replay"
    """``"replay"``: one transition per episode into a replay buffer, minibatches drawn
    from it (docs/fhddpg.md §3, §6). ``"fresh"``: every update draws a fresh batch of swept start
    states and simulates it, no replay (beyond the paper)."""
    exploration: str = "ou"
    """Behaviour action: ``"ou"`` = clip(mu_k(s) + OU noise) (docs/fhddpg.md §5; with
    ``sampling="fresh"`` every batch slot runs its own OU process); ``"uniform"`` =
    actions uniform over [u_min, u_max], independent of the actor (beyond the paper)."""
    lr_schedule: str = "constant"
    """``"constant"`` or ``"cosine"`` (decay from the learning rate to 0 within each step)."""
    weight_transfer: bool = False
    """Initialise step k from the trained step k+1 instead of the run's initial weights
    (Liu2022's FH-DDPG-SS idea)."""
    box: StartBox = field(default_factory=StartBox)
    """Box from which start states are swept (docs/fhddpg.md §4)."""
    normalize_inputs: bool = False
    """Scale observations (and the critic's action) to about [-1, 1] by the box and the
    input bounds before the first layer (beyond the paper)."""
    eval_every: int = 100
    """Episodes between calls of the evaluation hook while step 0 trains (paper Fig 4:
    100). >= 1."""
    device: str = "cpu"
    """Torch device of the networks: ``"cpu"`` or ``"cuda"``. The simulator stays on CPU."""
    dtype: str = "float32"
    """``"float32"``, or ``"bfloat16"``: the updates compute on bf16 working copies of the
    weights (refreshed after every Adam step; the targets under bf16 autocast), while the
    weights, Adam state and losses stay float32. Pays only on CPUs with native bf16 kernels
    (AVX-512, AMX) or a GPU; elsewhere it runs several times slower and warns."""
    compile: str = "off"
    """``"on"``: wrap the hand-written float32 gradients (:mod:`.grads`) in
    ``torch.compile`` (fused elementwise work; each run compiles once per process, tens
    of seconds, and needs a C++ compiler on CPU); ``"auto"``: only for ensembles of
    ``COMPILE_MIN_MEMBERS`` (15) or more, where it pays (README "Performance");
    ``"off"``. Same results up to float rounding. Ignored for the quadratic critic
    (autograd)."""
    target_norm: str = "none"
    """Critic-target normalisation per step (beyond the paper, docs/fhddpg.md §14).
    ``"none"``: the critic regresses the targets y. ``"std"``: before step k trains,
    ``target_norm_samples`` fresh targets give shift_k = mean(y) and scale_k = std(y);
    Q_k regresses (y - shift_k) / scale_k and its true value is scale_k * output + shift_k
    (stored with the step's weights)."""
    target_norm_samples: int = 4096
    """Transitions drawn (own random stream) to estimate each step's shift and scale
    (``target_norm="std"`` only). >= 2."""
    target_clamp: bool = False
    """Evaluate the targets' ``Q_k+1(s', mu_k+1(s'))`` at ``s'`` clipped, column by column,
    to the range step ``k+1``'s own start states were drawn from (beyond the paper,
    docs/fhddpg.md §14): the networks of step ``k+1`` are never asked about states they
    were not trained on, so their extrapolation errors cannot compound backward."""
    start_states: str = "box"
    """``"box"``: start states swept from ``box`` (docs/fhddpg.md §4). ``"rollout"``: two
    backward passes (beyond the paper, docs/fhddpg.md §14): pass 1 sweeps ``box``; each
    member then rolls out its pass-1 policy ``rollout_episodes`` times from the paper's
    initial state (training leader model), and pass 2 retrains every step with start
    states uniform in the box of the recorded states' per-column mean +- ``rollout_widen``
    x sqrt(3) x std (pooled over all steps)."""
    rollout_widen: float = 1.0
    """Half-width of pass 2's box in units of sqrt(3) x the recorded std (1 = a uniform
    box with the recorded std). ``start_states="rollout"`` only. >= 0."""
    rollout_centre: str = "pooled"
    """Pass 2's box: ``"pooled"``, one box from the roll-outs' states pooled over all
    steps; ``"step"``, one box per step centred on the roll-outs' mean at that step (the
    pooled spread as the floor of its width). ``start_states="rollout"`` only."""
    rollout_others: str = "box"
    """The other vehicles' start states: ``"box"``, column by column from the pass's box
    like the controlled vehicle's; ``"joint"``, copied together from one recorded roll-out
    at the same step (a uniformly drawn roll-out per start state), so what an SSDP does not
    observe keeps the relation it has on real trajectories to what it does (beyond the
    paper, docs/fhddpg.md §14). Pass 2 copies from the roll-outs of the pass-1 policies;
    pass 1 from ``rollout_episodes`` roll-outs recorded before training with the
    controlled vehicle at ``u = 0``. The controlled vehicle's start state is drawn as with
    ``"box"``."""
    rollout_others_widen: float = 1.0
    """With ``rollout_others="joint"``: every copied roll-out's deviation from its step's
    mean over the roll-outs is scaled by this factor (the other vehicles' states move
    together, so the relations between them are kept while each spreads wider). > 0."""
    rollout_prepass: str = "zero"
    """With ``rollout_others="joint"``: the controlled vehicle's inputs in the roll-outs
    recorded before pass 1. ``"zero"``: ``u = 0``, it coasts, so the followers behind it
    (whose states pass 1 copies) follow a vehicle that never reacts to anything and move
    alike in every roll-out; ``"uniform"``: ``u`` uniform over ``[u_min, u_max]`` at every
    step, from its own stream, so they move as they do behind a vehicle that acts. The
    vehicles ahead do not depend on it: their recorded states are the same either way
    (docs/fhddpg.md §14)."""
    rollout_leader: str = "fresh"
    """With ``rollout_others="joint"`` and a leader with memory (Gauss-Markov, drive-cycle
    segments): where a swept step's leader input ``u_0,k`` and the next ``u_0,k+1`` come
    from. ``"fresh"``: a two-step window of the leader's stationary law, independent of the
    start state; ``"joint"``: the roll-out the other vehicles' states are copied from, at
    the same step, so the leader's input is related to the platoon's state as in an episode
    (what an SSDP does not observe of it, it can then infer from what it does). An i.i.d.
    leader's inputs are independent of the past: no effect (the same bytes). Behind a
    leader broadcasting a plan, its plans too: ``"joint"`` copies the roll-out's next
    inputs (docs/fhddpg.md §14)."""
    rollout_own_log: str = "box"
    """With ``rollout_others="joint"`` under a channel, for an SSDP reading the vehicle's own
    past inputs (``+act<d>``): ``"box"``, the controlled vehicle's log of them is swept
    uniformly over the input range, as its own state is drawn from the box; ``"rollout"``,
    it is its roll-out's, as every sender's messages are, and paired with a start state
    drawn apart from them (16.8 % below the optimum against 2.4 % for P4+act3 at a delay of
    3 steps, docs/channel.md §6). No effect on other SSDPs."""
    rollout_init: str = "transfer"
    """Where pass 2's step ``k`` starts: ``"transfer"``, as in pass 1 (the initial weights,
    or pass 2's step ``k+1`` with ``weight_transfer``); ``"pass1"``, pass 1's trained
    networks of step ``k`` (pass 2 fine-tunes them). ``start_states="rollout"`` only."""
    rollout_lr_scale: float = 1.0
    """Factor on both learning rates in pass 2 (``start_states="rollout"``). > 0."""
    rollout_mix: float = 0.0
    """Fraction of pass 2's start states still drawn from ``box`` (pass 1's), so every step
    keeps meeting the paper's initial errors and states far from the roll-outs.
    ``start_states="rollout"`` only. In [0, 1]."""
    rollout_episodes: int = 1024
    """Roll-outs of the pass-1 policy recorded per member between the passes (and, with
    ``rollout_others="joint"``, of ``u = 0`` before pass 1). >= 2."""
    rollout_pass_episodes: int = 0
    """Episodes per step E of pass 2; 0 = ``episodes_per_step``. >= 0."""
    last_step_episodes: int = 0
    """Episodes of step ``K-2`` in every pass, the one step trained from the initial weights
    (every earlier one starts from its successor's with ``weight_transfer``); 0 = the
    pass's E. >= 0."""
    critic_form: str = "mlp"
    """``"mlp"``: the action joins the critic's second hidden layer (Table 2).
    ``"quadratic"``: the critic's MLP sees the observation only and outputs
    ``(v, g, c)``; ``Q = v + g a - softplus(c) a^2 / 2`` (beyond the paper,
    docs/fhddpg.md §14)."""
    critic_activation: str = "relu"
    """Activation of the critics' hidden layers: ``"relu"`` (Table 2), or the smooth
    ``"elu"`` or ``"tanh"``, whose ``Q_k`` has an action gradient continuous in the action
    (beyond the paper, docs/fhddpg.md §14). The actors stay relu."""
    paired_actions: bool = False
    """Draw every minibatch as ``B/2`` start states with two behaviour actions each (rows
    ``j`` and ``j + B/2``), the pair sharing its start state and the leader's inputs
    ``u_0,k``, ``u_0,k+1`` (and the channel's draws): common random numbers, so the
    difference of a pair's targets is the effect of the action alone (beyond the paper,
    docs/fhddpg.md §14). ``sampling="fresh"`` only; ``batch_size`` and
    ``target_norm_samples`` even (the statistics batch is paired too)."""
    pair_weight: float = 1.0
    """With ``paired_actions``: the critic's loss adds ``pair_weight`` times the mean over
    the pairs of ``((Q_j - Q_j') - (y_j - y_j'))^2``, the error in the action's effect
    (metrics report the plain loss). >= 0."""
    actor_distinct_states: bool = False
    """With ``paired_actions``: run the actor step on the ``B/2`` distinct start states
    (rows ``j < B/2``) instead of all ``B`` rows, whose second half repeats them. The
    actor's objective ``mean Q(s, mu(s))`` depends on the states alone, so objective and
    gradient are the same up to float rounding, at about half the actor step's cost
    (docs/fhddpg.md §14)."""
    critic_distinct_states: bool = False
    """With ``paired_actions``: the critic step computes what a pair shares, its first
    layer and the state part of its second (the action joins there), once per pair on
    ``B/2`` rows, forward and backward; the same loss and gradients up to float rounding,
    for about half the critic step's matmuls (docs/fhddpg.md §14)."""

    budget: str = "fixed"
    """Updates per step: ``"fixed"``, every step runs its ``E`` episodes (the paper);
    ``"adaptive"``, each member stops training a step once ``budget_criterion`` says,
    from the step's own data, that it has converged, after at least
    ``budget_min_updates`` and at most ``E`` updates; a stopped member leaves the batched
    update and the simulation (beyond the paper, docs/fhddpg.md §16)."""
    budget_min_updates: int = 50
    """Updates every member trains at each step before it may stop (``budget="adaptive"``;
    capped by the step's ``E``). >= 1."""
    budget_check_every: int = 25
    """Updates between two checks of the stopping criterion (``budget="adaptive"``). >= 1."""
    budget_probe_size: int = 256
    """Transitions of the step's held-out batch (own random stream, drawn like the step's
    training transitions): its start states are the actions' probe set, its targets the
    held-out TD error's (``budget="adaptive"``). >= 2, even with ``paired_actions``."""
    budget_criterion: str = "both"
    """When a member has converged (``budget="adaptive"``): ``"td"``, its critic's TD error on
    the held-out batch has not fallen by ``budget_td_tol`` below its best for
    ``budget_patience`` checks in a row; ``"actions"``, its actor's actions on the probe
    states moved by less than ``budget_action_tol`` (RMS) at ``budget_patience`` checks in a
    row; ``"both"``, both hold."""
    budget_td_tol: float = 0.02
    """Relative fall of the held-out TD error below its best that counts as still falling
    (``budget="adaptive"``). In [0, 1)."""
    budget_action_tol: float = 0.02
    """RMS change of the probe actions between two checks [m/s^2] below which the actor
    counts as steady (``budget="adaptive"``). >= 0."""
    budget_patience: int = 2
    """Consecutive checks a criterion must hold (``budget="adaptive"``). >= 1."""
    budget_tail: int = 0
    """Updates a member keeps training once ``budget_criterion`` holds, with its own
    learning rate decaying from the schedule's to 0 on a cosine over them; it stops at
    the tail's end (or at ``E``). 0: it stops at once (``budget="adaptive"``). >= 0."""

    def __post_init__(self) -> None:
        _int_at_least("episodes_per_step", self.episodes_per_step, 1)
        _int_at_least("batch_size", self.batch_size, 1)
        _int_at_least("buffer_size", self.buffer_size, 1)
        _int_at_least("eval_every", self.eval_every, 1)
        _int_at_least("target_norm_samples", self.target_norm_samples, 2)
        _int_at_least("rollout_episodes", self.rollout_episodes, 2)
        _int_at_least("rollout_pass_episodes", self.rollout_pass_episodes, 0)
        _int_at_least("last_step_episodes", self.last_step_episodes, 0)
        _int_at_least("budget_min_updates", self.budget_min_updates, 1)
        _int_at_least("budget_check_every", self.budget_check_every, 1)
        _int_at_least("budget_probe_size", self.budget_probe_size, 2)
        _int_at_least("budget_patience", self.budget_patience, 1)
        _int_at_least("budget_tail", self.budget_tail, 0)
        if not (_is_real(self.budget_td_tol) and 0.0 <= self.budget_td_tol < 1.0):
            raise ValueError(
                f"FHDDPGConfig.budget_td_tol: must be in [0, 1), got {self.budget_td_tol!r}"
            )
        if not (_is_real(self.budget_action_tol) and self.budget_action_tol >= 0.0):
            raise ValueError(
                f"FHDDPGConfig.budget_action_tol: must be >= 0, got {self.budget_action_tol!r}"
            )
        if not (_is_real(self.rollout_widen) and self.rollout_widen >= 0.0):
            raise ValueError(
                f"FHDDPGConfig.rollout_widen: must be >= 0, got {self.rollout_widen!r}"
            )
        if not (_is_real(self.rollout_others_widen) and self.rollout_others_widen > 0.0):
            raise ValueError(
                f"FHDDPGConfig.rollout_others_widen: must be > 0, got {self.rollout_others_widen!r}"
            )
        if not (_is_real(self.rollout_lr_scale) and self.rollout_lr_scale > 0.0):
            raise ValueError(
                f"FHDDPGConfig.rollout_lr_scale: must be > 0, got {self.rollout_lr_scale!r}"
            )
        if not (_is_real(self.rollout_mix) and 0.0 <= self.rollout_mix <= 1.0):
            raise ValueError(
                f"FHDDPGConfig.rollout_mix: must be in [0, 1], got {self.rollout_mix!r}"
            )
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            if (
                not isinstance(widths, tuple)
                or len(widths) < 1
                or any(not _is_int(w) or w < 1 for w in widths)
            ):
                raise ValueError(
                    f"FHDDPGConfig.{name}: needs a non-empty tuple of integers >= 1, got {widths!r}"
                )
        for name in ("lr_actor", "lr_critic"):
            _positive(name, getattr(self, name))
        if not (_is_real(self.ou_theta) and 0.0 <= self.ou_theta <= 1.0):
            raise ValueError(f"FHDDPGConfig.ou_theta: must be in [0, 1], got {self.ou_theta!r}")
        if not (_is_real(self.ou_sigma) and self.ou_sigma >= 0.0):
            raise ValueError(f"FHDDPGConfig.ou_sigma: must be >= 0, got {self.ou_sigma!r}")
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"FHDDPGConfig.{name}: must be one of {list(allowed)}, "
                    f"got {getattr(self, name)!r}"
                )
        for name in (
            "weight_transfer",
            "normalize_inputs",
            "target_clamp",
            "paired_actions",
            "actor_distinct_states",
            "critic_distinct_states",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"FHDDPGConfig.{name}: must be true or false, got {getattr(self, name)!r}"
                )
        if not (_is_real(self.pair_weight) and self.pair_weight >= 0.0):
            raise ValueError(f"FHDDPGConfig.pair_weight: must be >= 0, got {self.pair_weight!r}")
        for name in ("actor_distinct_states", "critic_distinct_states"):
            if getattr(self, name) and not self.paired_actions:
                raise ValueError(
                    f"FHDDPGConfig.{name}: needs paired_actions = true (only "
                    "paired minibatches repeat their start states)"
                )
        if self.paired_actions:
            if self.sampling != "fresh":
                raise ValueError(
                    'FHDDPGConfig.paired_actions: needs sampling = "fresh" (a replay '
                    "minibatch draws its rows one by one)"
                )
            for name in ("batch_size", "target_norm_samples", "budget_probe_size"):
                if getattr(self, name) % 2:
                    raise ValueError(
                        f"FHDDPGConfig.{name}: must be even with paired_actions (rows come "
                        f"in pairs), got {getattr(self, name)}"
                    )
        if not isinstance(self.box, StartBox):
            raise ValueError(f"FHDDPGConfig.box: must be a StartBox, got {type(self.box).__name__}")

    @property
    def passes(self) -> int:
        """Backward passes of a run: 2 with ``start_states="rollout"``, else 1."""
        return 2 if self.start_states == "rollout" else 1

    def replace(self, **changes: Any) -> FHDDPGConfig:
        """A validated copy with ``changes`` applied (unknown keys rejected)."""
        return FHDDPGConfig.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-ready dict (tuples become lists, the box a dict)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, StartBox):
                value = box_to_dict(value)
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FHDDPGConfig:
        """Build from a dict (e.g. a TOML table); unknown keys and bad values are rejected."""
        if not isinstance(data, Mapping):
            raise ValueError(f"FHDDPGConfig: needs a mapping, got {type(data).__name__}")
        reject_unknown_keys(cls, data, "FHDDPGConfig")
        conv: dict[str, Any] = {}
        for key, value in data.items():
            if key == "box":
                value = value if isinstance(value, StartBox) else box_from_dict(value)
            elif key in ("actor_hidden", "critic_hidden") and isinstance(value, list):
                value = tuple(value)
            conv[key] = value
        return cls(**conv)


def box_to_dict(box: StartBox) -> dict[str, Any]:
    """A :class:`StartBox` as a JSON-ready dict (``acc`` may be ``None``)."""
    return {
        f.name: (None if getattr(box, f.name) is None else list(getattr(box, f.name)))
        for f in dataclasses.fields(box)
    }


def box_from_dict(data: Any) -> StartBox:
    """Inverse of :func:`box_to_dict`; unknown keys rejected with ``box.`` in the message."""
    if not isinstance(data, Mapping):
        raise ValueError(f"FHDDPGConfig.box: needs a mapping, got {type(data).__name__}")
    reject_unknown_keys(StartBox, data, "FHDDPGConfig.box")
    conv: dict[str, Any] = {}
    for key, value in data.items():
        if value is not None:
            if not (
                isinstance(value, list | tuple)
                and len(value) == 2
                and all(_is_real(v) for v in value)
            ):
                raise ValueError(f"FHDDPGConfig.box.{key}: needs [low, high], got {value!r}")
            value = (float(value[0]), float(value[1]))
        conv[key] = value
    try:
        return StartBox(**conv)
    except ValueError as exc:
        raise ValueError(f"FHDDPGConfig.{exc}") from None


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _int_at_least(name: str, value: Any, low: int) -> None:
    if not _is_int(value) or value < low:
        raise ValueError(f"FHDDPGConfig.{name}: must be an integer >= {low}, got {value!r}")


def _positive(name: str, value: Any) -> None:
    if not (_is_real(value) and value > 0):
        raise ValueError(f"FHDDPGConfig.{name}: must be > 0, got {value!r}")


_FAST = {
    "actor_hidden": [64, 64],
    "critic_hidden": [64, 64],
    "lr_actor": 1e-4,
    "lr_critic": 1e-3,
    "sampling": "fresh",
    "exploration": "uniform",
    "normalize_inputs": True,
    "lr_schedule": "cosine",
    "weight_transfer": True,
}
CONFIG_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {**_FAST, "episodes_per_step": 500},
    "smoke": {
        **_FAST,
        "episodes_per_step": 50,
        "actor_hidden": [16, 16],
        "critic_hidden": [16, 16],
        "batch_size": 32,
        "lr_actor": 1e-3,
        "eval_every": 10,
    },
}
"""Overrides of the defaults by preset name. ``paper``: Table 2, E = 5000, replay (docs/fhddpg.md).
``quick``: departs from the paper (fresh swept batches every update, actions uniform over
the input range for the critic, inputs scaled by the box, cosine learning-rate decay within
each step, weight transfer, 64-64 networks, E = 500). ``smoke``: tiny, for CI."""


def preset(name: str, **changes: Any) -> FHDDPGConfig:
    """The config of preset ``name`` with ``changes`` applied (validated)."""
    if name not in CONFIG_PRESETS:
        raise ValueError(f"preset: unknown preset {name!r}; available: {sorted(CONFIG_PRESETS)}")
    return FHDDPGConfig.from_dict({**CONFIG_PRESETS[name], **changes})
