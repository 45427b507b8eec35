"""provenance.json: every train and reproduce records its session beside its results; a
resumed run appends one; publish leaves the file out."""

from __future__ import annotations

import datetime as dt
import json
import sys

import pytest

from test_faults import TINY_TOML  # the faults' tiny run: 4 steps of a 1-member ensemble
from v2xplatoon import provenance
from v2xplatoon.cli import main
from v2xplatoon.experiments.publish import publish
from v2xplatoon.fhddpg.trainer import FHDDPGTrainer


def _read(out):
    return json.loads((out / provenance.PROVENANCE).read_text())


def test_train_records_its_sessions_and_a_resume_appends_one(tmp_path, monkeypatch):
    cfg, out = tmp_path / "tiny.toml", tmp_path / "run"
    cfg.write_text(TINY_TOML)
    argv = ["train", "--config", str(cfg), "--out", str(out), "--backend", "serial", "--quiet"]
    monkeypatch.setattr(sys, "argv", ["v2xplatoon", *argv])
    train_step = FHDDPGTrainer.train_step
    calls = []

    def interrupted(self, k, *args, **kwargs):  # Ctrl-C while the third step trains
        calls.append(k)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return train_step(self, k, *args, **kwargs)

    monkeypatch.setattr(FHDDPGTrainer, "train_step", interrupted)
    assert main(argv) == 130
    (first,) = _read(out)["sessions"]
    assert first["status"] == "interrupted"
    monkeypatch.setattr(FHDDPGTrainer, "train_step", train_step)
    assert main(argv) == 0  # resumes at the third step
    assert main(argv) == 0  # finished: the cached result, a third session
    data = _read(out)
    sessions = data["sessions"]
    assert [s["status"] for s in sessions] == ["interrupted", "finished", "finished"]
    assert sessions[0] == first  # earlier sessions kept as they were
    for s in sessions:
        assert s["command"] == ["v2xplatoon", *argv]
        assert s["backend"] == "serial" and s["workers"] is None
        assert set(s["versions"]) == {*provenance.PACKAGES, "python"}
        assert s["versions"]["torch"] and s["versions"]["numpy"]
        assert s["commit"] is None or len(s["commit"]) == 40
        assert s["dirty"] in (None, True, False) and (s["commit"] is None) == (s["dirty"] is None)
        assert {"cpu_model", "logical_cores", "torch_threads"} <= set(s["machine"])
        assert s["machine"]["cpu_model"] and s["machine"]["logical_cores"] >= 1
        start, end = (dt.datetime.fromisoformat(s[k]) for k in ("start", "end"))
        assert start.utcoffset() == dt.timedelta(0) and start <= end
        assert s["wall_seconds"] >= 0 and s["cpu_seconds"] >= 0
        total = s["cpu_seconds_process"] + s["cpu_seconds_children"]
        assert s["cpu_seconds"] == pytest.approx(total, abs=2e-3)
    assert sessions[1]["wall_seconds"] > 0 and sessions[1]["cpu_seconds"] > 0  # it trained
    assert data["total"]["sessions"] == 3
    wall = sum(s["wall_seconds"] for s in sessions)
    assert data["total"]["wall_seconds"] == pytest.approx(wall, abs=1e-2)
    assert data["total"]["cpu_seconds"] == pytest.approx(
        sum(s["cpu_seconds"] for s in sessions), abs=1e-2
    )


def test_process_backend_records_its_pool_size(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with provenance.recording(out, "process", None):
        pass
    with provenance.recording(out, "process", 3):
        pass
    workers = [s["workers"] for s in _read(out)["sessions"]]
    assert workers[0] >= 1 and workers[1] == 3


def test_a_failed_session_is_recorded_and_the_error_passes(tmp_path):
    with pytest.raises(ValueError, match="boom"), provenance.recording(tmp_path, "serial"):
        raise ValueError("boom")
    (s,) = _read(tmp_path)["sessions"]
    assert s["status"] == "failed: ValueError"


def test_outside_a_git_checkout_the_commit_is_null(tmp_path):
    assert provenance.checkout(tmp_path) == {"commit": None, "dirty": None}


def test_publish_leaves_provenance_out(tmp_path):
    results, dest = tmp_path / "results", tmp_path / "dest"
    results.mkdir()
    (results / "table.md").write_text("| a |\n|---|\n| 1 |\n")
    with provenance.recording(results, "serial"):
        pass
    assert (results / provenance.PROVENANCE).exists()
    done = publish(results, dest)
    assert [p.name for p in done.copied] == ["table.md"]
    assert sorted(p.name for p in dest.iterdir()) == ["table.md"]
