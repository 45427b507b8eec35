"""``v2xplatoon reproduce platoon-ablation``: what each FH-DDPG option buys in the platoon.

Vehicle 4 of the *linear* platoon (every other follower on clipped LQR(P4)), where
each SSDP's optimum is known (docs/references.md): one training run per ablation
row, every row the platoon preset with some options switched, the same members
(``ssdps`` x seeds) and the same common test set. Per row and SSDP: the gap of each
seed's average to the SSDP's optimum, their mean and range, the worst run /
reference ratio, and with P4 and P5 the paired P5 - P4 difference across seeds
with its 95 % t-interval (its half-width is the "spread" that must be small for
Table 6 to resolve information). Files: ``ablation.md``, ``ablation.csv`` and the
run folders under ``runs/`` (rerun to resume).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from v2xplatoon.experiments.common import collect_returns, run_all
from v2xplatoon.experiments.optimum import optimum_gap_rows, optimum_returns, write_gap_table
from v2xplatoon.experiments.presets import preset
from v2xplatoon.runs.folder import RunFolder, run_dir
from v2xplatoon.runs.spec import TrainSpec, read_spec
from v2xplatoon.runs.train import run_identity, train_job
from v2xplatoon.seeds import VALIDATION_SEED

__all__ = ["AblationRow", "ABLATION_ROWS", "ablation_base", "reproduce_ablation", "reusable"]

# The platoon `quick` preset's earlier settings, named explicitly, so that each row trains
# with the settings it was measured with (run identity compares resolved settings, so a
# default named here equals the default unnamed in the specs of the runs of that time).
_UNPAIRED = {"paired_actions": False}
"""Before ``paired_actions``: unpaired minibatches (rows ``b64-p2e400`` and before)."""
_ZERO_PREPASS = {"rollout_prepass": "zero", **_UNPAIRED}
"""Before ``rollout_prepass = "uniform"``: the roll-outs before pass 1 at ``u = 0`` (rows
``b64-e400`` and before)."""
_BATCH_128 = {"batch_size": 128, "rollout_pass_episodes": 0, **_ZERO_PREPASS}
"""Before batches of 64 with ``E = 400`` in pass 2: batches of 128 and pass 2 as pass 1
(rows ``e200`` and before)."""
_BEFORE = {**_BATCH_128, "rollout_centre": "pooled", "critic_hidden": [64, 64]}
"""Before pass 2's box was centred per step and the critics widened (rows up to
``widened``)."""
_OFF = {
    **_BEFORE,
    "target_norm": "none",
    "start_states": "box",
    "rollout_others": "box",
    "rollout_others_widen": 1.0,
    "critic_form": "mlp",
}
"""The options beyond the paper's protocol, all off."""


@dataclass(frozen=True)
class AblationRow:
    """One row: a name, a label and the FH-DDPG / PlatoonParams overrides of the preset."""

    name: str
    label: str
    fhddpg: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)


ABLATION_ROWS: tuple[AblationRow, ...] = (
    AblationRow(
        "none", "quick learner, box start states, raw targets (not the paper's learner)", _OFF
    ),
    AblationRow("target-norm", "targets normalised per step", {**_OFF, "target_norm": "std"}),
    AblationRow("rollout", "start states from own roll-outs", {**_OFF, "start_states": "rollout"}),
    AblationRow(
        "joint",
        "start states from own roll-outs, other vehicles copied from roll-outs",
        {**_OFF, "start_states": "rollout", "rollout_others": "joint"},
    ),
    AblationRow(
        "both",
        "both, other vehicles drawn column by column",
        {**_OFF, "target_norm": "std", "start_states": "rollout"},
    ),
    AblationRow(
        "unwidened",
        "both + other vehicles copied from roll-outs",
        {**_BEFORE, "rollout_others": "joint", "rollout_others_widen": 1.0},
    ),
    AblationRow("widened", "both + other vehicles copied from roll-outs, widened 1.5x", _BEFORE),
    AblationRow(
        "b128",
        "both + copied, widened 1.5x + pass-2 box per step, critic 128-128 (batches of 128)",
        _BATCH_128,
    ),
    AblationRow("e200", "the same with E = 200", {**_BATCH_128, "episodes_per_step": 200}),
    AblationRow(
        "b64",
        "the same with batches of 64",
        {"rollout_pass_episodes": 0, **_ZERO_PREPASS},
    ),
    AblationRow(
        "b64-e400",
        "the same with batches of 64 at E = 400",
        {"episodes_per_step": 400, "rollout_pass_episodes": 0, **_ZERO_PREPASS},
    ),
    AblationRow(
        "b64-p2e400",
        "the same with batches of 64, pass 2 at E = 400",
        _UNPAIRED,
    ),
    AblationRow("preset", "the same with paired actions (the preset)", {}),
    AblationRow(
        "quadratic",
        "both + critic quadratic in the action",
        {**_OFF, "target_norm": "std", "start_states": "rollout", "critic_form": "quadratic"},
    ),
    AblationRow(
        "hand-tuned",
        "hand-tuned box e_p +-0.5, e_v +-1.0 and reward x20 (fitted to test episodes)",
        {
            **_OFF,
            "box": {
                "spacing_error": [-0.5, 0.5],
                "speed_error": [-1.0, 1.0],
                "other_acc": [-1.5, 1.5],
            },
        },
        {"reward_scale": 0.1},
    ),
)
"""The rows of the README's ablation table, first to last."""


def ablation_base(preset_name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The platoon preset's spec, evaluated on the validation seed: the ablation is where the
    preset's options are chosen, so it never looks at the test episodes (docs/seeds.md)."""
    return {**preset("platoon", preset_name, overrides)["spec"], "eval_seed": VALIDATION_SEED}


def _spec(base: Mapping[str, Any], row: AblationRow, ssdps: Sequence[str]) -> TrainSpec:
    spec = dict(base)
    return TrainSpec.from_dict(
        {
            **spec,
            "scenario": "platoon",
            "vehicle": 4,
            "ssdps": list(ssdps),
            "params": {**spec.get("params", {}), **row.params},
            "fhddpg": {**spec.get("fhddpg", {}), **row.fhddpg},
            "others": {},
        }
    )


def reusable(spec: TrainSpec, folder: str | Path) -> bool:
    """Whether the finished run in ``folder`` trained ``spec``'s members: the same settings
    in every field but ``ssdps``, of which it trained at least ``spec``'s (each member's
    result does not depend on the ensemble it trained in, docs/fhddpg.md §9)."""
    try:
        other = read_spec(folder)
        RunFolder(folder).read_eval_returns()
    except (OSError, ValueError):
        return False
    # resolved settings, defaults filled in: a run recorded before a field existed trained
    # with its default
    mine, theirs = run_identity(spec), run_identity(other)
    same = all(mine[k] == theirs.get(k) for k in mine if k != "ssdps")
    return same and set(mine["ssdps"]) <= set(theirs["ssdps"])


def reproduce_ablation(
    out_dir: str | Path,
    preset_name: str = "quick",
    backend: str = "process",
    workers: int | None = None,
    quiet: bool = False,
    overrides: Mapping[str, Any] | None = None,
    rows: Sequence[str] | None = None,
    ssdps: Sequence[str] = ("P4", "P5"),
    reuse: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """Train every ablation row (resuming finished ones), then write the ablation table.

    ``rows`` picks rows by name (default all); ``overrides`` replace FH-DDPG fields of
    the preset in every row before the row's own settings. A row whose members a finished
    run folder in ``reuse`` already trained (:func:`reusable`, e.g. ``reproduce platoon``'s
    ``runs/vehicle4_linear`` for the ``preset`` row) is read from there instead of trained.
    """
    known = {r.name: r for r in ABLATION_ROWS}
    chosen = list(known) if rows is None else list(rows)
    unknown = [r for r in chosen if r not in known]
    if unknown:
        raise ValueError(f"rows: unknown {unknown}; available: {list(known)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = ablation_base(preset_name, overrides)
    base_scale = _spec(base, AblationRow("", ""), ssdps).platoon_params().reward_scale
    specs = {name: _spec(base, known[name], ssdps) for name in chosen}
    own = {name: run_dir(out, f"ablation-{name}") for name in chosen}
    folders = {}
    for name, spec in specs.items():
        found = [Path(d) for d in reuse if reusable(spec, d)]
        folders[name] = found[0] if found else own[name]
    jobs = [train_job(f"ablation-{n}", specs[n], d) for n, d in folders.items() if d == own[n]]
    run_all(jobs, "platoon ablation", backend, workers, quiet)
    table: list[dict[str, Any]] = []
    for name, spec in specs.items():
        # returns on the preset's reward scale, whatever the row's (the hand-tuned row x20)
        unit = base_scale / spec.platoon_params().reward_scale
        drl = collect_returns([folders[name]])
        refs = optimum_returns(spec, tuple(ssdps))
        table += optimum_gap_rows(
            name, {s: drl[s] * unit for s in ssdps}, {s: refs[s] * unit for s in ssdps}
        )
    seeds = len(base.get("seeds", [0]))
    note = (
        f"Preset `{preset_name}`; {seeds} seeds per row, one common set of validation episodes "
        f"({base.get('eval_episodes', 200)} episodes, seed {base['eval_seed']}). gap = distance "
        "of a seed's average below the SSDP's optimum (optimal-linear for P4..TPLF, lqr-full "
        "for P5/P6), mean over seeds "
        "(range in brackets); worst run / ref: the largest ratio of a run's average to its "
        "reference (1 = optimal); P5 - P4: the paired difference of the seeds' averages, on the "
        "preset's reward scale in every row."
    )
    labels = {n: known[n].label for n in chosen}
    title = "Ablation: FH-DDPG options, vehicle 4 of the linear platoon"
    reused = {n: d for n, d in folders.items() if d != own[n]}
    if reused:
        note += (
            " Rows read from finished runs: "
            + "; ".join(f"`{n}` from `{'/'.join(d.parts[-3:])}`" for n, d in reused.items())
            + "."
        )
    write_gap_table(out, "ablation", title, table, labels, note)
    return {"rows": table}
