"""``v2xplatoon analyze string-stability``: ``||Gamma_i||_inf`` of a platoon of linear
reference controllers (docs/references.md §11).

:func:`analyze_string_stability` builds the platoon (every follower on the controller,
or one follower on it and the others on clipped LQR(P4), as ``evaluate`` does) and
computes :func:`~v2xplatoon.control.string_stability.string_stability`;
:func:`write_string_stability` writes ``string_stability_hinf.{csv,json,md}`` and
``fig_string_stability.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from v2xplatoon.control.registry import make_controller, make_task_controller
from v2xplatoon.control.string_stability import (
    StringStability,
    stationary_step,
    string_stability,
)
from v2xplatoon.io import atomic_write_json, atomic_write_text, write_csv
from v2xplatoon.scenarios import make_task, scenario_params
from v2xplatoon.sim.ssdp import get_ssdp

__all__ = ["analyze_string_stability", "write_string_stability", "FILES"]

FILES = (
    "string_stability_hinf.csv",
    "string_stability_hinf.json",
    "string_stability_hinf.md",
    "fig_string_stability.png",
)
"""What :func:`write_string_stability` writes."""


def analyze_string_stability(
    controller: str = "lqr",
    scenario: str = "platoon",
    ssdp: str | None = None,
    vehicle: int | None = None,
    quantity: str = "e_p",
    step: int | None = None,
    leader_std: float = 1.0,
) -> tuple[StringStability, dict[str, Any]]:
    """``(result, setting)`` for reference ``controller`` on ``ssdp`` (default P3 two-vehicle,
    P4 platoon).

    ``vehicle=None``: every follower runs ``controller`` (each designed given the others on
    clipped LQR(P4) where the controller needs them, e.g. optimal-linear); else only
    ``vehicle`` does and the others run clipped LQR(P4). ``setting`` describes the platoon
    in words and fields (for the files). ``step`` defaults to
    :func:`~v2xplatoon.control.string_stability.stationary_step`.
    """
    params = scenario_params(scenario)
    name = get_ssdp(ssdp if ssdp is not None else ("P3" if scenario == "two-vehicle" else "P4"))
    if name.age_max:
        raise ValueError(f"ssdp: {name.name} has age columns; reference controllers ignore ages")
    if vehicle is None:
        context = {"leader_std": leader_std}
        ctrls = {
            j: make_controller(controller, params, j, name, context)
            for j in range(1, params.n_vehicles)
        }
        who = f"every follower on {controller} ({name.name})"
    else:
        task = make_task(scenario, ssdp=name, vehicle=vehicle, leader_std=leader_std)
        ctrls = {**task.controllers, vehicle: make_task_controller(controller, task, leader_std)}
        who = f"vehicle {vehicle} on {controller} ({name.name}), the others on clipped LQR (P4)"
    if step is None:
        step = stationary_step(controller, params.horizon)
    try:
        result = string_stability(params, ctrls, quantity, step)
    except ValueError as exc:
        if "is not linear" not in str(exc):
            raise
        raise ValueError(
            f"controller: {controller!r} is not linear; the frequency response needs linear "
            "feedback (e.g. lqr, lqr-full, optimal-linear, cacc, cacc-plf)"
        ) from None
    setting = {
        "controller": controller,
        "scenario": scenario,
        "ssdp": name.name,
        "vehicle": vehicle,
        "platoon": who,
    }
    return result, setting


def write_string_stability(
    result: StringStability, setting: dict[str, Any], out: str | Path
) -> Path:
    """Write :data:`FILES` into ``out`` (created); returns the Markdown file's path."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    rows = [{**setting, **r} for r in result.rows()]
    write_csv(folder / FILES[0], rows, list(rows[0]))
    atomic_write_json(folder / FILES[1], {**setting, **result.to_dict()})
    title = f"## String stability: {setting['platoon']}, {setting['scenario']}"
    atomic_write_text(folder / FILES[2], result.to_markdown(title))
    result.plot(folder / FILES[3], title=setting["platoon"])
    return folder / FILES[2]
