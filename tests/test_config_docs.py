"""docs/config.md is generated from the dataclasses (v2xplatoon.docs_config): it cannot drift."""

import dataclasses
import re
from pathlib import Path

import pytest

from v2xplatoon.docs_config import config_markdown, field_docs
from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.runs.spec import TrainSpec
from v2xplatoon.sim.channel import ChannelConfig
from v2xplatoon.sim.leader import LeaderConfig
from v2xplatoon.sim.params import PlatoonParams
from v2xplatoon.sim.task import StartBox

PAGE = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def test_the_committed_page_is_the_generated_one():
    assert PAGE.read_text() == config_markdown(), (
        "docs/config.md is stale: run `python -m v2xplatoon.docs_config > docs/config.md`"
    )


def _rows(text: str, heading: str) -> dict[str, list[str]]:
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `(\w+)` \|", line)
        if m:
            rows[m.group(1)] = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
    return rows


@pytest.mark.parametrize(
    ("cls", "heading", "skip"),
    [
        (TrainSpec, "## Top-level keys", {"params", "fhddpg", "channel", "ssdp", "leader"}),
        (PlatoonParams, "## `[params]`", {"name"}),
        (FHDDPGConfig, "## `[fhddpg]`", set()),
        (StartBox, "## `[fhddpg.box]`", set()),
        (ChannelConfig, "## `[channel]`", set()),
        (LeaderConfig, "## `[leader]`", set()),
    ],
)
def test_every_field_has_a_documented_row(cls, heading, skip):
    rows = _rows(config_markdown(), heading)
    names = [f.name for f in dataclasses.fields(cls) if f.name not in skip and f.repr]
    assert list(rows) == names
    docs = field_docs(cls)
    for name in names:
        assert docs.get(name), f"{cls.__name__}.{name} has no docstring"
        assert rows[name][-1].startswith(docs[name].replace("``", "`")[:20]), name


def test_units_defaults_and_allowed_values_come_from_the_code():
    text = config_markdown()
    top = _rows(text, "## Top-level keys")
    assert top["leader_std"][2:5] == ["`1.0`", "m/s^2", ">= 0"]
    assert top["scenario"][4] == '`"two-vehicle"`, `"platoon"`'
    assert top["preset"][4] == '`"paper"`, `"quick"`, `"smoke"`'
    fh = _rows(text, "## `[fhddpg]`")
    # columns: key, type, paper, quick, smoke, unit, allowed, meaning
    assert fh["episodes_per_step"][2:5] == ["`5000`", "`500`", "`50`"]
    assert fh["buffer_size"][3:5] == ["same", "same"]
    assert fh["ou_sigma"][5:7] == ["m/s^2", ">= 0"]
    assert fh["ou_theta"][6] == "[0, 1]"
    assert fh["sampling"][6] == '`"replay"`, `"fresh"`'
    params = _rows(text, "## `[params]`")
    assert params["driveline_tau"][3] == "`[0.45, 0.5, 0.25, 0.2, 0.1, 0.3]`"  # platoon
    assert params["dt"][4:6] == ["s", "> 0"]
    channel = _rows(text, "## `[channel]`")
    assert channel["loss"][4] == "[0, 1)" and channel["delay"][3] == "steps"
