"""Run identity: folders are matched by their resolved settings, checkpoints by a config hash;
folders written before either (literal specs, checkpoints without a hash) keep resuming."""

from __future__ import annotations

import json

import pytest
import torch

from test_experiments import _Stop, _stop_after
from v2xplatoon.experiments.ablation import ABLATION_ROWS, _spec
from v2xplatoon.experiments.presets import PRESETS, preset, without_unset
from v2xplatoon.fhddpg.config import FHDDPGConfig
from v2xplatoon.runs.backends import run_jobs
from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.runs.spec import TrainSpec, spec_record
from v2xplatoon.runs.train import CONFIG_HASH_KEY, run_identity, train_job, train_run

TINY = {
    "scenario": "two-vehicle",
    "ssdps": ["P3"],
    "seeds": [0, 1],
    "eval_episodes": 6,
    "convergence_episodes": 2,
    "params": {"horizon": 6},
    "fhddpg": {
        "episodes_per_step": 10,
        "actor_hidden": [8, 8],
        "critic_hidden": [8, 8],
        "batch_size": 8,
        "eval_every": 5,
    },
}
EXPLICIT = {  # the same run, some defaults named: another literal spec, the same settings
    **TINY,
    "vehicle": 1,
    "params": {**TINY["params"], "reward_scale": 0.005},
    "fhddpg": {**TINY["fhddpg"], "paired_actions": False, "rollout_prepass": "zero"},
}
RESULTS = ("eval_returns.csv", "eval.json", "convergence.csv")


def _strip_hashes(folder):
    """Rewrite every checkpoint as the code before the config hash wrote it."""
    for path in (folder / "checkpoints").glob("*.pt"):
        state = torch.load(path, weights_only=True)
        assert state.pop(CONFIG_HASH_KEY) is not None
        torch.save(state, path)


# --- the ablation rows without the BEFORE_* shims ---------------------------------------------

_OLD_PAIRED = {"paired_actions": None}
_OLD_PREPASS = {"rollout_prepass": None, **_OLD_PAIRED}
_OLD_BATCH_128 = {"batch_size": None, "rollout_pass_episodes": None, **_OLD_PREPASS}
_OLD_SHIM = {  # row -> the shim it was built on before the rows named the defaults
    **{
        name: _OLD_BATCH_128
        for name in (
            "none",
            "target-norm",
            "rollout",
            "joint",
            "both",
            "unwidened",
            "widened",
            "b128",
            "e200",
            "quadratic",
            "hand-tuned",
        )
    },
    "b64": {"rollout_pass_episodes": None, **_OLD_PREPASS},
    "b64-e400": {"rollout_pass_episodes": None, **_OLD_PREPASS},
    "b64-p2e400": _OLD_PAIRED,
    "preset": {},
}


@pytest.mark.parametrize("preset_name", sorted(PRESETS["platoon"]))
def test_ablation_rows_resolve_as_their_old_literal_specs(preset_name):
    """Each row names explicitly what its shim left unset (``None``: the default); both
    specs resolve to one FHDDPGConfig and one run identity, while their literals differ."""
    assert set(_OLD_SHIM) == {r.name for r in ABLATION_ROWS}
    base = preset("platoon", preset_name)["spec"]
    for row in ABLATION_ROWS:
        new = _spec(base, row, ["P4", "P5"])
        shim = _OLD_SHIM[row.name]
        literal = {**base["fhddpg"], **row.fhddpg, **shim}  # the shim's keys kept unset
        old = FHDDPGConfig.from_dict(without_unset(literal))
        assert new.fhddpg_config() == old, row.name
        assert all(key in new.fhddpg for key in shim), row.name  # named now
        old_spec = TrainSpec.from_dict({**new.to_dict(), "fhddpg": without_unset(literal)})
        assert run_identity(old_spec) == run_identity(new), row.name
        assert (old_spec.to_dict() == new.to_dict()) == (not shim), row.name


# --- run folders -------------------------------------------------------------------------------


def test_explicit_defaults_resume_a_run_written_without_them(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_run(TINY, full)
    with pytest.raises(_Stop):
        train_run(TINY, cut, progress=_stop_after(2))
    recorded = (cut / "config.json").read_bytes()
    train_run(EXPLICIT, cut)  # resumes: the same resolved settings
    assert (cut / "config.json").read_bytes() == recorded  # the earlier record is kept
    for name in RESULTS:
        assert (cut / name).read_bytes() == (full / name).read_bytes(), name
    assert TrainSpec.from_dict(EXPLICIT).to_dict() != TrainSpec.from_dict(TINY).to_dict()


def test_a_folder_of_the_code_before_hashes_and_resolved_identity_resumes(tmp_path):
    """config.json records the literal spec and the checkpoints carry no hash, as the code
    before wrote them; the resumed run ends on the files of an uninterrupted one."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_run(EXPLICIT, full)
    with pytest.raises(_Stop):
        train_run(TINY, cut, progress=_stop_after(3))
    _strip_hashes(cut)
    (cut / "config.json").write_text(json.dumps(spec_record(TrainSpec.from_dict(TINY))))
    train_run(EXPLICIT, cut)
    for name in RESULTS:
        assert (cut / name).read_bytes() == (full / name).read_bytes(), name
    hashes = {
        torch.load(p, weights_only=True).get(CONFIG_HASH_KEY)
        for p in (cut / "checkpoints").glob("*.pt")
    }
    assert None in hashes and len(hashes) == 2  # old checkpoints kept, new ones hashed


def test_other_settings_and_foreign_checkpoints_are_refused(tmp_path):
    with pytest.raises(_Stop):
        train_run(TINY, tmp_path, progress=_stop_after(2))
    other = {**TINY, "fhddpg": {**TINY["fhddpg"], "batch_size": 4}}
    with pytest.raises(
        ValueError, match=r"different settings \(differs in \['fhddpg.batch_size'\]"
    ):
        train_run(other, tmp_path)
    path = RunFolder(tmp_path).checkpoint(4)
    state = torch.load(path, weights_only=True)
    torch.save({**state, CONFIG_HASH_KEY: "0123456789abcdef"}, path)
    with pytest.raises(ValueError, match=rf"^checkpoint {path}: written by a run with other"):
        train_run(TINY, tmp_path)


def test_a_finished_job_is_found_under_a_spec_written_differently(tmp_path):
    out = tmp_path / "run"
    (done,) = run_jobs([train_job("t", TrainSpec.from_dict(TINY), out)], backend="serial")
    assert done.status == "done"
    job = train_job("t", TrainSpec.from_dict(EXPLICIT), out)
    assert job.spec == TrainSpec.from_dict(TINY).to_dict()  # the recorded spec: same key
    (again,) = run_jobs([job], backend="serial")
    assert again.status == "cached" and again.summary == done.summary
    other = TrainSpec.from_dict({**TINY, "eval_episodes": 5})
    assert train_job("t", other, out).spec == other.to_dict()
    with pytest.raises(ValueError, match="different settings"):
        run_jobs([train_job("t", other, out)], backend="serial")


def test_config_hash_sees_settings_not_how_they_are_written(monkeypatch):
    from v2xplatoon.runs.train import config_hash

    tiny, explicit = TrainSpec.from_dict(TINY), TrainSpec.from_dict(EXPLICIT)
    assert config_hash(tiny) == config_hash(explicit)
    other = TrainSpec.from_dict({**TINY, "fhddpg": {**TINY["fhddpg"], "batch_size": 4}})
    assert config_hash(other) != config_hash(tiny)
    before = config_hash(tiny)
    to_dict = FHDDPGConfig.to_dict  # a field added later, at the default runs trained with
    monkeypatch.setattr(FHDDPGConfig, "to_dict", lambda self: {**to_dict(self), "new": 1})
    assert config_hash(tiny) == before
