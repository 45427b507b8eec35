"""The Python API of training runs: :func:`train`, :func:`load_run`, :class:`Run`.

Documented in docs/python-api.md.

A run is a folder (docs/experiments.md §6); :class:`Run` reads it. Every number it
returns is a *performance*: the sum over the episode of the reward of eq13,

    J = sum_{k=0}^{K-1} r_k,   r_k = -(e_p,k^2 + 0.1 e_v,k^2 + 0.1 u_k^2) * 5e-3,

with ``e_p`` [m], ``e_v`` [m/s], ``u`` [m/s^2] of the controlled follower (so ``J`` is
dimensionless and <= 0; higher is better), summarised as the mean and std over test
episodes. Test episodes are drawn from a seed (common random numbers): every member of a
run and every reference controller evaluated with one seed and one number of episodes sees
the same leader inputs, so their differences are paired.

The CLI calls these functions (``v2xplatoon train``; ``evaluate RUN_DIR`` runs
:func:`~v2xplatoon.runs.train.evaluate_run_dir`, which :meth:`Run.evaluate` calls), and
:func:`import_module` is ``v2xplatoon --import MODULE``: a user module that registers
controllers and SSDPs before a command runs.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import sys
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.runs.spec import TrainSpec, load_policies, load_spec, read_spec, spec_from_config

__all__ = ["Run", "train", "load_run", "as_spec", "import_module"]

Config = TrainSpec | Mapping[str, Any] | str | Path
"""A train config: a :class:`TrainSpec`, a dict of its TOML tables, or a TOML/JSON file."""


class Run:
    """A run folder written by :func:`train` (or ``v2xplatoon train``, or a reproduction).

    ``Run(path)`` reads nothing until asked; :attr:`spec` raises ``ValueError`` when
    ``path`` is not an FH-DDPG run folder. Reading the spec registers the SSDPs the run
    declares (``[ssdp.NAME]``), so a fresh process can load and evaluate its policies.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.folder = RunFolder(self.path)

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    @property
    def spec(self) -> TrainSpec:
        """The run's :class:`TrainSpec` (from ``config.json``)."""
        return read_spec(self.path)

    def policies(self) -> dict[tuple[str, int], Any]:
        """Every member's trained policy: ``(ssdp, seed) -> FHDDPGPolicy``, SSDP-major.

        A policy maps ``obs (B, dim)`` at step ``k`` to ``u (B,)`` [m/s^2] (``.act(obs, k)``).
        ``ValueError`` when the run has not finished.
        """
        return load_policies(self.path)

    def policy(self, ssdp: str, seed: int) -> Any:
        """The trained policy of member ``(ssdp, seed)``."""
        spec = self.spec
        if (ssdp, seed) not in spec.members:
            raise ValueError(f"{self.path}: no member ({ssdp!r}, {seed}); members: {spec.members}")
        return self.folder.load_policy(ssdp, seed, spec.member_ssdp(ssdp))

    def summary(self) -> dict[str, dict[str, Any]]:
        """The evaluation written when training ended (``eval.json``): member name
        (``SSDP_seedS``) -> ``{mean, std, ...}`` on the run's own test set (``eval_episodes``
        episodes of ``eval_seed``)."""
        if not self.folder.eval_summary.exists():
            raise ValueError(f"{self.path}: no {self.folder.eval_summary.name} (not finished)")
        import json

        data: dict[str, dict[str, Any]] = json.loads(self.folder.eval_summary.read_text())
        return data

    def evaluate(
        self,
        episodes: int | None = None,
        seed: int | None = None,
        channel: Any = None,
        fallback: Any = None,
    ) -> dict[str, dict[str, Any]]:
        """Every member on a test set: member name -> summary.

        The summary holds ``mean`` and ``std`` of the performance ``J`` over ``episodes``
        (module docstring; ``std`` with ``ddof=1``), ``min_gap`` [m] (smallest gap, eq5),
        ``collisions`` (episodes with a gap <= 0), ``episodes``, ``seed``, ``vehicle`` and, in
        a platoon, ``spacing_amplification`` ``(N-2,)``: for i = 2..N-1 the mean over episodes
        of ``||e_p,i||_2 / ||e_p,i-1||_2`` over the steps. Defaults: the run's
        own test set, ``eval_episodes`` episodes of ``eval_seed``. The same numbers as
        ``v2xplatoon evaluate RUN_DIR --episodes N --seed-run S [--channel ...]``.

        ``fallback`` (a :class:`~v2xplatoon.control.fallback.FallbackConfig`, or its text
        ``"age=N[,back=M]"``) makes every member that reads V2X fields fall back to on-board
        control while its messages are stale (docs/channel.md §10; needs a channel, the
        run's or ``channel``): to the run's P1 member of its seed, else ACC. Its summary
        then has a ``fallback`` entry (``onboard_law``, ``onboard_fraction``, ``switches``).
        """
        from v2xplatoon.runs.train import evaluate_run_dir

        fallback = _fallback_config(fallback)
        if fallback is not None and channel is None and self.spec.channel is None:
            raise ValueError("fallback: needs a channel (the run's or channel=)")
        result = evaluate_run_dir(
            self.path, episodes=episodes, seed=seed, channel=channel, fallback=fallback
        )
        members: dict[str, dict[str, Any]] = result["members"]
        return members

    def reference(
        self,
        controller: str = "lqr",
        ssdp: str | None = None,
        episodes: int | None = None,
        seed: int | None = None,
        train_seed: int | None = None,
        fallback: Any = None,
    ) -> dict[str, Any]:
        """A reference controller (``v2xplatoon controllers list``) on the run's task and
        test set, paired with :meth:`evaluate`'s numbers: the same summary keys.

        ``ssdp`` defaults to the scenario's (P3 two-vehicle, P4 platoon); ``train_seed``
        picks which seed's trained other followers drive (default the run's first seed).
        Reference controllers ignore age columns: under ``age = true`` they act on the base SSDP.
        Where every follower is linear and the channel absent or perfect the summary also
        has ``string_stability_hinf`` (docs/references.md §11).
        ``fallback`` (a FallbackConfig or its text; the run needs a channel) wraps the
        reference: ACC on board, or the same controller on P1 with ``onboard=p1``
        (docs/channel.md §10).
        """
        from v2xplatoon.control.registry import make_task_controller
        from v2xplatoon.sim.evaluation import evaluate_task
        from v2xplatoon.sim.ssdp import get_ssdp

        spec = self.spec
        name = ssdp if ssdp is not None else ("P3" if spec.scenario == "two-vehicle" else "P4")
        task = spec.task(name, spec.seeds[0] if train_seed is None else train_seed)
        if task.ssdp.age_max:
            task = dataclasses.replace(task, ssdp=get_ssdp(name.partition("+age")[0]))
        ctrl = make_task_controller(controller, task, spec.leader_std)
        config = _fallback_config(fallback)
        wrapped = None
        if config is not None:
            from v2xplatoon.control.fallback import onboard_reference, with_fallback

            if task.channel is None:
                raise ValueError("fallback: needs a channel; this run trained without one")
            onboard = onboard_reference(controller, task, config, spec.leader_std)
            ctrl = wrapped = with_fallback(ctrl, onboard, config, task)
        episodes = spec.eval_episodes if episodes is None else episodes
        res = evaluate_task(task, ctrl, episodes, spec.eval_seed if seed is None else seed)
        out = {"controller": controller, "ssdp": task.ssdp.name, **res.summary()}
        if task.channel is None or task.channel.is_perfect:  # as `v2xplatoon evaluate` prints
            from v2xplatoon.control.string_stability import linear_hinf, stationary_step

            step = stationary_step(controller, task.params.horizon)
            hinf = linear_hinf(task.params, {**task.controllers, task.vehicle: ctrl}, step)
            if hinf is not None:
                out["string_stability_hinf"] = hinf
        if wrapped is not None and config is not None:
            law = getattr(wrapped.onboard, "name", type(wrapped.onboard).__name__)
            out["fallback"] = {**config.to_dict(), "onboard_law": law, **wrapped.stats()}
        return out


def _fallback_config(fallback: Any) -> Any:
    """A FallbackConfig from a config, its text or ``None``."""
    from v2xplatoon.control.fallback import FallbackConfig, parse_fallback

    if fallback is None or isinstance(fallback, FallbackConfig):
        return fallback
    if isinstance(fallback, str):
        return parse_fallback(fallback)
    raise TypeError(f"fallback: needs a FallbackConfig or its text, got {type(fallback).__name__}")


def as_spec(config: Config) -> TrainSpec:
    """The :class:`TrainSpec` of ``config``: a spec as it is, a dict or a file read as a
    train config (:func:`~v2xplatoon.runs.spec.spec_from_config`: one naming no learner,
    neither ``preset`` nor ``fhddpg`` fields, is refused)."""
    if isinstance(config, TrainSpec):
        return config
    if isinstance(config, Mapping):
        return spec_from_config(config)
    return load_spec(config)


def train(
    config: Config,
    out_dir: str | Path,
    *,
    backend: str = "serial",
    workers: int | None = None,
    quiet: bool = True,
) -> Run:
    """Train (or resume, or find finished) the run of ``config`` in ``out_dir``.

    One FH-DDPG ensemble, a member per ``(ssdp, seed)``: for each decision step
    ``k = K-2, ..., 0`` (backward induction, docs/fhddpg.md) ``episodes_per_step``
    updates of actor ``mu_k`` and critic ``Q_k``; the policy acts with ``mu_k`` at step
    ``k`` and ``u = 0`` at the last step ``K-1``. Then every member is evaluated on the
    run's test set (:meth:`Run.summary`).

    SSDPs registered in this process but not built in (``register_ssdp``) are recorded in
    the run's spec as ``[ssdp.NAME]`` declarations, so the folder evaluates in a fresh
    process and process workers know them. ``backend``: ``"serial"`` (here),
    ``"process"`` or ``"ray"`` (docs/experiments.md). ``ValueError`` on a bad config or a
    folder holding another run; :class:`~v2xplatoon.runs.backends.JobsFailed` when
    training fails.
    """
    from v2xplatoon.experiments.common import run_all
    from v2xplatoon.runs.train import train_job

    spec = with_declarations(as_spec(config))
    run_all([train_job("train", spec, out_dir)], "FH-DDPG", backend, workers, quiet)
    return Run(out_dir)


def load_run(path: str | Path) -> Run:
    """The :class:`Run` of a run folder; ``ValueError`` when it holds no FH-DDPG run."""
    run = Run(path)
    run.spec  # noqa: B018 - validates the folder (and registers its declared SSDPs)
    return run


def with_declarations(spec: TrainSpec) -> TrainSpec:
    """``spec`` with a ``[ssdp.NAME]`` declaration of every member SSDP that is registered
    in this process but not built in (``+age`` and ``+planH`` variants by their base SSDP)."""
    from v2xplatoon.sim.ssdp import BUILTIN_SSDPS, get_ssdp, ssdp_to_dict

    declared = dict(spec.ssdp or {})
    for name in spec.ssdps:
        base = get_ssdp(name).name.partition("+")[0]
        if base not in BUILTIN_SSDPS and base not in declared:
            declared[base] = ssdp_to_dict(get_ssdp(base))
    if declared == (spec.ssdp or {}):
        return spec
    return dataclasses.replace(spec, ssdp=declared)


def import_module(name: str) -> ModuleType:
    """Import the user module ``name``: a dotted module name on ``sys.path`` or a path to a
    ``.py`` file (imported as its file stem). What it registers at import - controllers
    (:func:`~v2xplatoon.control.registry.register_controller`), SSDPs
    (:func:`~v2xplatoon.sim.ssdp.register_ssdp`), CLI commands
    (:data:`~v2xplatoon.cli.PARSER_BUILDERS`) - is then known to this process.

    Any failure is a one-line ``ValueError`` naming the module.
    """
    path = Path(name)
    try:
        if name.endswith(".py") or path.is_file():
            if not path.is_file():
                raise FileNotFoundError(f"no file {path}")
            known = sys.modules.get(path.stem)
            if known is not None and Path(getattr(known, "__file__", "")) == path.resolve():
                return known  # imported once per process, as a dotted name is
            found = importlib.util.spec_from_file_location(path.stem, path.resolve())
            if found is None or found.loader is None:
                raise ImportError(f"{path} is not a Python module")
            module = importlib.util.module_from_spec(found)
            sys.modules[path.stem] = module
            try:
                found.loader.exec_module(module)
            except BaseException:
                del sys.modules[path.stem]
                raise
            return module
        return importlib.import_module(name)
    except Exception as exc:  # noqa: BLE001 - a user module may raise anything
        text = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(
            f"cannot import {name}: {type(exc).__name__}" + (f": {text}" if text else "")
        ) from None
