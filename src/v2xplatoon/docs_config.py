"""Generate docs/config.md, the reference of every train-config field, from the dataclasses.

``python -m v2xplatoon.docs_config > docs/config.md`` writes it; tests/test_config_docs.py
fails when the committed page differs, so the page cannot drift from the code. Each row
comes from a dataclass field: its name, TOML type, default, the unit and allowed values
read from its attribute docstring (``[m/s^2]``, ``>= 1``, ``in [0, 1]``) or from the
choices the code checks, and the docstring itself. Attribute docstrings are not kept at
run time, so they are read from the source with :mod:`ast`.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import re
import textwrap
from collections.abc import Callable, Iterable, Sequence
from functools import cache
from typing import Any

__all__ = ["field_docs", "config_markdown", "main"]

_UNIT = re.compile(r"\[((?:m|s|steps|packets)(?:/s(?:\^2)?)?)\]")
_RANGE = re.compile(r"(?<![\w`])((?:>=|<=|>|<) ?-?\d[\d.e-]*)")
_INTERVAL = re.compile(r"\b[Ii]n `?(\[-?[\d.]+, -?[\d.]+[\])])")
_ROLE = re.compile(r":\w+:`~?(?:[\w.]+\.)?([^`]+)`")


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of dataclass ``cls``: field name -> text (whitespace collapsed)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    out: dict[str, str] = {}
    for stmt, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(stmt, ast.AnnAssign)
            and isinstance(stmt.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            out[stmt.target.id] = " ".join(nxt.value.value.split())
    return out


def _markdown(text: str) -> str:
    """reST inline markup of a docstring as Markdown, safe inside a table cell."""
    text = _ROLE.sub(lambda m: f"`{m.group(1)}`", text).replace("``", "`")
    return text.replace("|", "\\|")


def _unit(doc: str) -> str:
    m = _UNIT.search(doc.replace("``", ""))
    return m.group(1) if m else "–"


def _allowed(doc: str, annotation: str, choices: Sequence[Any] | None) -> str:
    if choices is not None:
        return ", ".join(f"`{json.dumps(c)}`" for c in choices)
    if annotation.startswith("bool"):
        return "`true`, `false`"
    m = _INTERVAL.search(doc.replace("``", ""))
    if m:
        return m.group(1)
    found = _RANGE.findall(doc.replace("``", ""))
    return ", ".join(dict.fromkeys(f.rstrip(".") for f in found)) or "–"


def _toml_type(annotation: str) -> str:
    base, _, rest = annotation.partition(" | ")
    names = {
        "int": "integer",
        "float": "number",
        "bool": "boolean",
        "str": "string",
        "tuple[int, ...]": "list of integers",
        "tuple[float, ...]": "list of numbers",
        "tuple[float, float]": "[low, high]",
        "tuple[float, float, float]": "list of 3 numbers",
        "tuple[str, ...]": "list of strings",
        "dict[str, Any]": "table",
        "dict[str, str]": "table",
        "dict[str, dict[str, Any]]": "tables",
        "StartBox": "table",
    }
    out = names.get(base, base)
    return out + (" or unset" if rest == "None" else "")


_SAME = "same"
"""A preset column's entry where the preset keeps the default."""
_REQUIRED = "required"


def _value(value: Any) -> str:
    if value is None:
        return "unset"
    if value is _SAME or value is _REQUIRED:
        return str(value)
    if dataclasses.is_dataclass(value):
        return "(table below)"
    if isinstance(value, tuple):
        value = list(value)
    return f"`{json.dumps(value)}`"


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _table(
    cls: type,
    columns: Sequence[tuple[str, Callable[[dataclasses.Field[Any]], Any]]],
    choices: dict[str, Sequence[Any]] | None = None,
    skip: Iterable[str] = (),
    units: dict[str, str] | None = None,
    types: dict[str, str] | None = None,
) -> str:
    """One Markdown row per field of ``cls``: key, type, value columns, unit, allowed, text."""
    docs = field_docs(cls)
    head = ["key", "type", *(name for name, _ in columns), "unit", "allowed", "meaning"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.repr:  # repr=False: internal state, not a config key
            continue
        doc = docs.get(f.name, "")
        annotation = str(f.type)
        cells = [
            f"`{f.name}`",
            (types or {}).get(f.name, _toml_type(annotation)),
            *(_value(get(f)) for _, get in columns),
            (units or {}).get(f.name, _unit(doc)),
            _allowed(doc, annotation, (choices or {}).get(f.name)),
            _markdown(doc),
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def config_markdown() -> str:
    """The text of docs/config.md."""
    from v2xplatoon.fhddpg.config import CHOICES, CONFIG_PRESETS, FHDDPGConfig
    from v2xplatoon.runs.spec import TrainSpec
    from v2xplatoon.scenarios import SCENARIOS, scenario_params
    from v2xplatoon.sim.channel import ChannelConfig
    from v2xplatoon.sim.leader import LEADER_KINDS, LeaderConfig
    from v2xplatoon.sim.params import PlatoonParams
    from v2xplatoon.sim.ssdp import QUANTITIES, SELECTORS, SSDP, Field
    from v2xplatoon.sim.task import StartBox

    default = [("default", _default)]
    spec = _table(
        TrainSpec,
        default,
        {"scenario": SCENARIOS, "preset": list(CONFIG_PRESETS)},
        skip=("params", "fhddpg", "channel", "ssdp", "leader"),
    )
    scenario = [
        (f"{name}", lambda f, n=name: getattr(scenario_params(n), f.name)) for name in SCENARIOS
    ]
    params = _table(
        PlatoonParams, scenario, units={"initial_error": "m, m/s, m/s^2"}, skip=("name",)
    )
    presets = [
        (f"`{name}`" if name != "paper" else "default (`paper`)", _preset_value(name))
        for name in ("paper", "quick", "smoke")
    ]
    fhddpg = _table(FHDDPGConfig, presets, dict(CHOICES))
    box = _table(StartBox, default)
    channel = _table(ChannelConfig, default)
    leader = _table(LeaderConfig, default, {"model": list(LEADER_KINDS)})
    declaration = {"topology": "custom", "description": "", "fields": _REQUIRED}
    declared = _table(
        SSDP,
        [("default", lambda f: declaration[f.name])],
        skip=("name", "age_max"),
        types={"fields": "list of tables"},
    )
    field = _table(
        Field,
        [("default", lambda f: _REQUIRED)],
        {"vehicles": SELECTORS, "quantities": (*QUANTITIES, "state")},
    )
    return TEMPLATE.format(
        spec=spec,
        params=params,
        fhddpg=fhddpg,
        box=box,
        channel=channel,
        leader=leader,
        ssdp=declared,
        field=field,
        presets=" | ".join(f'"{p}"' for p in CONFIG_PRESETS),
    )


def _preset_value(name: str) -> Callable[[dataclasses.Field[Any]], Any]:
    def get(f: dataclasses.Field[Any]) -> Any:
        from v2xplatoon.fhddpg.config import CONFIG_PRESETS

        value = CONFIG_PRESETS[name].get(f.name, _default(f))
        return value if name == "paper" or f.name in CONFIG_PRESETS[name] else _SAME

    return get


TEMPLATE = """\
# Train-config reference

<!-- Generated by `python -m v2xplatoon.docs_config > docs/config.md` from the dataclasses'
fields and docstrings; tests/test_config_docs.py fails when this page differs. -->

Every key of a `v2xplatoon train --config FILE.toml` file (and of the dict
`v2xplatoon.api.train` takes), with its TOML type, default, unit and allowed
values. Unknown keys are refused with a one-line error naming them and the
allowed keys; a value out of range with one naming the field and the range.
A config that names no learner, neither `preset` nor `[fhddpg]` fields, is
refused too: it would train the paper's Table 2 learner for hours; write
`preset = "paper"` to mean that.

```toml
preset = "quick"              # the learner: {presets}; [fhddpg] overrides it
scenario = "two-vehicle"
ssdps = ["P3", "MYPLF"]
seeds = [0, 1]
[params]
horizon = 50
[fhddpg]
episodes_per_step = 300
[ssdp.MYPLF]                  # an SSDP declared as data (docs/ssdps.md §5)
topology = "PLF"
fields = [
    {{ vehicles = "pred", quantities = ["acc", "u"] }},
    {{ vehicles = "leader", quantities = ["acc"] }},
]
```

`preset` brings only the FH-DDPG learner (the `[fhddpg]` columns below), not
the other settings of a reproduction's preset (its horizon, test episodes,
seeds, grouping): those keep the defaults of this page unless the config sets
them (the reproductions' own settings: [presets.md](presets.md)). The run
folder's `config.json` records the spec as written (`preset` and `[ssdp]` only
when set) and the settings it resolves to (`fhddpg_resolved`, `params_resolved`).

## Top-level keys

{spec}

## `[params]`: the platoon (PlatoonParams, docs/model.md §9)

Overrides of the scenario's parameters; the columns are the two scenarios'
values. Per-vehicle lists have one entry per vehicle, the leader first.

{params}

## `[fhddpg]`: the learner (FHDDPGConfig, docs/fhddpg.md)

The fields over the `preset`'s values (`same`: the preset keeps the default).

{fhddpg}

## `[fhddpg.box]`: the start-state box (StartBox, docs/fhddpg.md §4)

{box}

## `[channel]`: a V2X channel (ChannelConfig, docs/channel.md)

Unset: no channel. A table (even empty, the perfect channel) puts every
vehicle's V2X fields through the channel in training and in the run's evaluations.

{channel}

## `[leader]`: the leader model (LeaderConfig, docs/leaders.md)

Unset: the i.i.d. Gaussian leader of `leader_std`. Only the fields of the
chosen `model` may be set (`preview` goes with any); `leader_std` must then
stay 1.

{leader}

## `[ssdp.NAME]`: an SSDP declared as data (docs/ssdps.md §5)

{ssdp}

Each entry of `fields` is a table:

{field}

## `[others]`: trained other followers

`VEHICLE = "RUN_DIR"` pairs: follower `VEHICLE` drives the policy that run
folder trained with the same seed (its P4 member if it has one, else its first
SSDP's); followers not listed drive clipped LQR on P4.
"""


def main() -> None:
    """Print the page (``python -m v2xplatoon.docs_config > docs/config.md``)."""
    print(config_markdown(), end="")


if __name__ == "__main__":
    main()
