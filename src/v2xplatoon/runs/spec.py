"""What one training run does: :class:`TrainSpec`, read from a TOML file or a run folder.

A spec names the scenario, the controlled follower, its SSDPs and seeds (one
ensemble member per pair), the test set, and the run folders of trained
other followers. :func:`read_spec` reads it back from a run folder's
``config.json``, :func:`load_policies` and :func:`policy_for_seed` the
policies a finished run folder holds (docs/experiments.md §6).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from v2xplatoon.control.lqr import default_controllers
from v2xplatoon.control.safety import parse_safety
from v2xplatoon.memory import check_training_memory
from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.scenarios import SCENARIOS, make_task, scenario_params
from v2xplatoon.sim.channel import ChannelConfig, observed_ssdp
from v2xplatoon.sim.leader import LeaderConfig, LeaderModel, make_leader
from v2xplatoon.sim.params import PlatoonParams, from_dict, reject_unknown_keys
from v2xplatoon.sim.rollout import Controller
from v2xplatoon.sim.ssdp import declare_ssdp, ssdp_from_dict, ssdp_to_dict

__all__ = [
    "TrainSpec",
    "load_spec",
    "spec_from_config",
    "spec_record",
    "read_spec",
    "load_policies",
    "policy_for_seed",
    "SPEC_VERSION",
]

SPEC_VERSION = 1
"""Version of the ``config.json`` record; a folder of another version is refused."""


@dataclass(frozen=True)
class TrainSpec:
    """What one training run does (``v2xplatoon train --config FILE.toml``).

    TOML layout (every field: docs/config.md): top-level keys below, plus tables
    ``[params]`` (PlatoonParams overrides), ``[fhddpg]`` (FHDDPGConfig fields over the
    ``preset``, e.g. ``episodes_per_step``), ``[others]`` (``vehicle = "run folder"`` of
    trained other followers), ``[channel]``
    (:class:`~v2xplatoon.sim.channel.ChannelConfig` fields, e.g. ``loss = 0.3``,
    ``delay = 2``, ``age = true``: train under a V2X channel, docs/channel.md §6) and
    ``[ssdp.NAME]`` (an SSDP declared as data, docs/ssdps.md §5) and ``[leader]``
    (:class:`~v2xplatoon.sim.leader.LeaderConfig` fields, e.g. ``model = "gauss-markov"``,
    ``rho = 0.9``: a leader with memory, docs/leaders.md).

    ``preset`` and ``ssdp`` are recorded in ``config.json`` only when set, so the records
    of runs that use neither are the same as before these fields existed.
    """

    scenario: str = "two-vehicle"
    """``"two-vehicle"`` or ``"platoon"`` (the paper's 5-follower platoon)."""
    vehicle: int | None = None
    """Controlled follower, in 1..N-1; default 1 (two-vehicle) or 4 (platoon)."""
    ssdps: tuple[str, ...] = ("P3",)
    """SSDPs to train (one ensemble member per SSDP and seed)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds (>= 0)."""
    leader_std: float = 1.0
    """Std of the leader's Gaussian input before clipping [m/s^2]; >= 0."""
    params: dict[str, Any] = field(default_factory=dict)
    """Overrides of the scenario's PlatoonParams (e.g. ``horizon``)."""
    fhddpg: dict[str, Any] = field(default_factory=dict)
    """FHDDPGConfig fields; unset fields keep the paper's Table 2 defaults."""
    others: dict[str, str] = field(default_factory=dict)
    """Follower index -> run folder of its trained policies (matched by seed); followers not
    listed run clipped LQR on P4."""
    eval_episodes: int = 200
    """Test episodes per member (paper: 200); >= 1."""
    eval_seed: int = 2022
    """Seed of the common test set: the same episodes for every SSDP, seed and reference."""
    convergence_episodes: int = 10
    """Test episodes of each Fig 4 point (paper: 10); >= 1."""
    curve_steps: tuple[int, ...] = ()
    """Decision steps ``k`` (in ``0..K-2``) whose training is followed by a learning curve
    (``step_curves.csv``): every ``eval_every`` episodes of step ``k``'s last pass, each
    member's return-to-go from the states clipped LQR reaches at step ``k`` of
    ``convergence_episodes`` episodes, beside LQR's own (docs/fhddpg.md §11). Evaluation
    only: training is the same with or without it. Not under a channel."""
    threads: int = 0
    """torch threads for this run (0: leave the process default); >= 0."""
    channel: ChannelConfig | None = None
    """The V2X channel every vehicle's V2X fields go through, in training and in the run's
    evaluations; ``None``: no channel. In TOML and ``config.json`` a ``[channel]`` table of
    its fields, read once by :meth:`from_dict`."""
    channel_table: dict[str, Any] | None = field(default=None, compare=False, repr=False)
    """The ``[channel]`` table as :meth:`from_dict` read it, written back unchanged so that a
    run folder's ``config.json`` record keeps its bytes; ``None``: ``channel.to_dict()``.
    Use :meth:`with_channel` to change the channel."""
    preset: str | None = None
    """FH-DDPG preset the ``[fhddpg]`` fields override: ``"smoke"`` (seconds, for tests),
    ``"quick"`` (minutes) or ``"paper"`` (Table 2, E = 5000: hours per run); the presets are
    :data:`~v2xplatoon.fhddpg.config.CONFIG_PRESETS` (docs/presets.md). Only the learner: the
    other fields of the spec keep their own defaults. ``None``: the ``[fhddpg]`` fields over
    Table 2 (a TOML config must then set some, :func:`load_spec`)."""
    ssdp: dict[str, dict[str, Any]] | None = None
    """SSDPs declared as data, name -> ``{fields, topology, description}`` (TOML
    ``[ssdp.NAME]``, docs/ssdps.md §5); registered when the spec is built, so a run folder
    that records them evaluates in a fresh process. ``None``: none declared."""
    leader: LeaderConfig | None = None
    """The leader model (TOML ``[leader]``, docs/leaders.md); ``None``: the i.i.d. Gaussian of
    ``leader_std`` (and the run's record has no ``leader``, as before the field existed)."""
    safety: str | None = None
    """A safety filter (``--safety`` text, e.g. ``"cbf"`` or ``"cbf:margin=1"``) every
    follower's input goes through, in training and in the run's evaluations: the filter in
    the loop, part of the environment the model-free learner acts in (docs/safety.md §8);
    ``None``: none (and the run's record has no ``safety``)."""

    def __post_init__(self) -> None:
        if self.ssdp is not None:  # before the SSDP names below are looked up
            if not isinstance(self.ssdp, Mapping):
                raise ValueError("ssdp: needs tables [ssdp.NAME] (docs/ssdps.md §5)")
            for name, table in self.ssdp.items():
                declare_ssdp(ssdp_from_dict(name, table))
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario: must be one of {list(SCENARIOS)}, got {self.scenario!r}")
        if not self.ssdps:
            raise ValueError("ssdps: needs at least one SSDP")
        if not self.seeds or any(not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ValueError(f"seeds: needs integers >= 0, got {list(self.seeds)}")
        if len(set(self.seeds)) != len(self.seeds) or len(set(self.ssdps)) != len(self.ssdps):
            raise ValueError("seeds/ssdps: entries must be unique")
        for name in ("eval_episodes", "convergence_episodes"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {getattr(self, name)!r}")
        if not isinstance(self.threads, int) or self.threads < 0:
            raise ValueError(f"threads: must be an integer >= 0, got {self.threads!r}")
        if self.safety is not None:
            if not isinstance(self.safety, str):
                raise ValueError(f"safety: needs --safety text (e.g. 'cbf'), got {self.safety!r}")
            parse_safety(self.safety)  # a one-line error naming the bad field
        if self.channel is not None and not isinstance(self.channel, ChannelConfig):
            raise TypeError(
                f"channel: needs a ChannelConfig (a [channel] table: TrainSpec.from_dict), "
                f"got {type(self.channel).__name__}"
            )
        if self.channel is None and self.channel_table is not None:
            raise ValueError("channel_table: given without a channel")
        if self.leader is not None:
            if not isinstance(self.leader, LeaderConfig):
                raise TypeError("leader: needs a LeaderConfig (a [leader] table: from_dict)")
            if self.leader_std != 1.0:
                raise ValueError("leader_std: not with [leader]; set the std in [leader]")
        self.fhddpg_config()  # validates the table
        self._check_curve_steps()
        self.platoon_params()
        check_training_memory(self)  # before the references below allocate (K, ...) gains
        for s in self.ssdps:  # validates vehicle and SSDPs
            self.task(s, self.seeds[0], check_others=False)

    def _check_curve_steps(self) -> None:
        steps = self.curve_steps
        if not steps:
            return
        last = self.platoon_params().horizon - 2
        if any(not isinstance(k, int) or not 0 <= k <= last for k in steps):
            raise ValueError(f"curve_steps: needs decision steps in 0..{last}, got {list(steps)}")
        if len(set(steps)) != len(steps):
            raise ValueError(f"curve_steps: entries must be unique, got {list(steps)}")
        if self.channel is not None:
            raise ValueError("curve_steps: learning curves are not measured under a channel")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainSpec:
        """Build from a dict (TOML); unknown keys rejected, lists become tuples, the
        ``channel`` table a :class:`ChannelConfig`."""
        reject_unknown_keys(cls, data, "train config")
        if "channel_table" in data:  # a field, but the record's "channel" fills it
            raise ValueError("train config: unknown key(s) ['channel_table']; use [channel]")
        conv = dict(data)
        for key in ("ssdps", "seeds", "curve_steps"):
            if key in conv:
                conv[key] = tuple(conv[key])
        if "others" in conv:
            conv["others"] = {str(k): str(v) for k, v in conv["others"].items()}
        if conv.get("channel") is not None:
            conv["channel_table"] = dict(conv["channel"])
            conv["channel"] = ChannelConfig.from_dict(conv["channel_table"])
        if conv.get("leader") is not None:
            conv["leader"] = LeaderConfig.from_dict(conv["leader"])
        if isinstance(conv.get("ssdp"), Mapping):  # the canonical form, as config.json records
            conv["ssdp"] = {
                str(name): ssdp_to_dict(ssdp_from_dict(str(name), table))
                for name, table in conv["ssdp"].items()
            }
        return cls(**conv)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = dataclasses.asdict(self)
        table = out.pop("channel_table")
        if self.channel is None:  # records of runs without a channel stay as they were
            del out["channel"]
        else:  # serialised here only: the table as read, else the config's fields
            out["channel"] = table if table is not None else self.channel.to_dict()
        for key in ("preset", "ssdp", "leader", "safety"):  # records without them stay as they were
            if out[key] is None:
                del out[key]
        if self.leader is not None:
            out["leader"] = self.leader.to_dict()
        out["ssdps"], out["seeds"] = list(self.ssdps), list(self.seeds)
        if self.curve_steps:
            out["curve_steps"] = list(self.curve_steps)
        else:  # records of runs without learning curves stay as they were
            del out["curve_steps"]
        return out

    def platoon_params(self) -> PlatoonParams:
        """The scenario preset with ``params`` overrides applied."""
        return from_dict({**scenario_params(self.scenario).to_dict(), **self.params})

    def leader_model(self, params: PlatoonParams) -> LeaderModel:
        """The leader the run trains behind on ``params``: ``[leader]``, else the i.i.d.
        Gaussian of ``leader_std``."""
        return (
            make_leader(params, self.leader_std)
            if self.leader is None
            else self.leader.build(params)
        )

    def with_channel(self, channel: ChannelConfig | None) -> TrainSpec:
        """This spec under another channel (its record then writes ``channel.to_dict()``)."""
        return dataclasses.replace(self, channel=channel, channel_table=None)

    def member_ssdp(self, ssdp: str) -> str:
        """The SSDP member ``ssdp``'s policy observes under the run's channel
        (:func:`~v2xplatoon.sim.channel.observed_ssdp`: its age variant under ``age = true``)."""
        return observed_ssdp(ssdp, self.channel).name

    def fhddpg_config(self) -> Any:
        """The validated FHDDPGConfig: the ``fhddpg`` fields over ``preset`` (else Table 2)."""
        from v2xplatoon.fhddpg.config import FHDDPGConfig, preset

        if self.preset is None:
            return FHDDPGConfig.from_dict(self.fhddpg)
        if not isinstance(self.fhddpg, Mapping):
            raise ValueError(f"fhddpg: needs a table of FHDDPGConfig fields, got {self.fhddpg!r}")
        return preset(self.preset, **self.fhddpg)

    @property
    def controlled(self) -> int:
        """The controlled follower's index."""
        if self.vehicle is not None:
            return self.vehicle
        return 1 if self.scenario == "two-vehicle" else 4

    def task(self, ssdp: str, seed: int, check_others: bool = True) -> Any:
        """The VehicleTask of member ``(ssdp, seed)``, other followers resolved for ``seed``."""
        p = self.platoon_params()
        others: dict[int, Controller] = dict(default_controllers(p, None))
        if check_others:
            for key, folder in self.others.items():
                others[int(key)] = policy_for_seed(folder, seed, int(key), self)
        return make_task(
            self.scenario,
            ssdp=ssdp,
            vehicle=self.controlled,
            params=p,
            controllers={j: c for j, c in others.items() if j != self.controlled},
            leader_std=self.leader_std,
            leader=None if self.leader is None else self.leader.build(p),
            channel=self.channel,
            safety=parse_safety(self.safety),
        )

    @property
    def members(self) -> list[tuple[str, int]]:
        """``(ssdp, seed)`` of every member, SSDP-major."""
        return [(s, seed) for s in self.ssdps for seed in self.seeds]

    def run_index(self, seed: int) -> int:
        """The table's "Run r" column of ``seed`` (1-based, in the order of ``seeds``)."""
        return self.seeds.index(seed) + 1


def load_spec(path: str | Path) -> TrainSpec:
    """Read a TOML (or JSON) train config (:func:`spec_from_config`); errors name the file
    and the field."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"config: {p} does not exist")
    try:
        data = tomllib.loads(p.read_text()) if p.suffix != ".json" else json.loads(p.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"config: {p} is not valid TOML/JSON ({exc})") from None
    try:
        return spec_from_config(data)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config {p}: {exc}") from None


def spec_from_config(data: Mapping[str, Any]) -> TrainSpec:
    """The spec of a train config a user wrote (a TOML file's tables, or a dict).

    As :meth:`TrainSpec.from_dict`, but a config that names no learner, neither ``preset``
    nor ``[fhddpg]`` fields, is refused: it would silently train the paper's Table 2 learner,
    hours per run. ``preset = "paper"`` says so explicitly. Records in ``config.json`` are
    read with :meth:`TrainSpec.from_dict` (those of ``reproduce --preset paper`` runs name
    no learner either).
    """
    spec = TrainSpec.from_dict(data)
    if spec.preset is None and not spec.fhddpg:
        raise ValueError(
            'the config names no learner: set preset = "smoke" | "quick" | "paper" or '
            "[fhddpg] fields (unset, FH-DDPG trains the paper's Table 2 learner, hours per "
            'run: write preset = "paper" to mean it; docs/config.md)'
        )
    return spec


def spec_record(spec: TrainSpec) -> dict[str, Any]:
    """The ``config.json`` record of a run: the spec and the settings it resolves to."""
    return {
        "version": SPEC_VERSION,
        "spec": spec.to_dict(),
        "fhddpg_resolved": spec.fhddpg_config().to_dict(),
        "params_resolved": spec.platoon_params().to_dict(),
    }


def read_spec(run_dir: str | Path) -> TrainSpec:
    """The spec in ``run_dir``'s config.json; ``ValueError`` for no run or another version."""
    folder = RunFolder(run_dir)
    data = folder.read_config()
    if data.get("version") != SPEC_VERSION:
        raise ValueError(f"{folder.config}: written by another version ({data.get('version')})")
    if "spec" not in data:
        raise ValueError(f"{folder.config}: not an FH-DDPG training run")
    return TrainSpec.from_dict(data["spec"])


def load_policies(run_dir: str | Path) -> dict[tuple[str, int], Any]:
    """Every trained member policy of a finished run: ``(ssdp, seed) -> FHDDPGPolicy``."""
    folder = RunFolder(run_dir)
    spec = read_spec(run_dir)
    return {(s, seed): folder.load_policy(s, seed, spec.member_ssdp(s)) for s, seed in spec.members}


def policy_for_seed(
    run_dir: str | Path, seed: int, vehicle: int, expect: TrainSpec | None = None
) -> Any:
    """The policy of follower ``vehicle`` trained with ``seed`` in ``run_dir`` (its P4 member
    if it has one, else its first SSDP's).

    With ``expect`` (the spec whose ``[others]`` names ``run_dir``) the run must also have
    been trained in the same scenario and with the same horizon: a time-indexed policy of
    another horizon or platoon would act on the wrong steps or vehicles.
    """
    root = Path(run_dir)
    spec = read_spec(root)
    if spec.controlled != vehicle:
        raise ValueError(f"others: {root} trained vehicle {spec.controlled}, not {vehicle}")
    if expect is not None:
        if spec.scenario != expect.scenario:
            raise ValueError(
                f"others: {root} trained vehicle {vehicle} in scenario {spec.scenario!r}, "
                f"this run is {expect.scenario!r}"
            )
        theirs, ours = spec.platoon_params().horizon, expect.platoon_params().horizon
        if theirs != ours:
            raise ValueError(
                f"others: {root} trained vehicle {vehicle} with horizon {theirs}, "
                f"this run has horizon {ours}"
            )
    if seed not in spec.seeds:
        raise ValueError(f"others: {root} has no run with seed {seed} (seeds {list(spec.seeds)})")
    ssdp = "P4" if "P4" in spec.ssdps else spec.ssdps[0]
    return RunFolder(root).load_policy(ssdp, seed, spec.member_ssdp(ssdp))
