"""A fault campaign, each fault driven for real: a read-only and a full file system (tmpfs
mounts), a second process writing the same folder, corrupt and foreign checkpoints.

Every fault ends in a one-line ``v2xplatoon ...: error: ...`` (exit status 2) naming the
path, and the rerun after the fault is mended gives the same files as an uninterrupted run.
The mounts need root and a kernel that lets this process mount tmpfs; elsewhere those
tests are skipped with the reason.
"""

import contextlib
import csv
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from v2xplatoon.cli import main

TINY_TOML = """scenario = "two-vehicle"
ssdps = ["P3"]
seeds = [0]
eval_episodes = 4
convergence_episodes = 2
[params]
horizon = 5
[fhddpg]
episodes_per_step = 6
actor_hidden = [8, 8]
critic_hidden = [8, 8]
batch_size = 4
eval_every = 3
"""

OTHER_TOML = TINY_TOML.replace("actor_hidden = [8, 8]", "actor_hidden = [6, 6]").replace(
    "critic_hidden = [8, 8]", "critic_hidden = [6, 6]"
)
"""Another configuration: its checkpoints have other shapes."""


def _train_argv(config, out):
    return ["train", "--config", str(config), "--out", str(out), "--backend", "serial", "--quiet"]


def _one_line_error(capsys, *needles):
    """The captured stderr: exactly one line, naming every needle, no traceback."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("v2xplatoon ") and ": error: " in lines[0], err
    assert "Traceback" not in err and "weights_only" not in err, err
    for needle in needles:
        assert str(needle) in lines[0], (needle, err)
    return lines[0]


def _metrics_without_timing(path):
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _same_run(a: Path, b: Path) -> None:
    """Run folders ``a`` and ``b`` hold the same files with the same bytes (metrics.csv
    except its wall-clock column; provenance.json, the sessions' timings, only exists)."""

    def files(root):
        return sorted(
            p.relative_to(root).as_posix()
            for p in root.rglob("*")
            if p.is_file() and p.name not in (".lock", "error.txt")
        )

    assert files(a) == files(b)
    for name in files(a):
        if name == "provenance.json":
            continue
        if name == "metrics.csv":
            assert _metrics_without_timing(a / name) == _metrics_without_timing(b / name)
        else:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert not list(a.rglob("*.tmp")) and not (a / "error.txt").exists()


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    root = tmp_path_factory.mktemp("configs")
    (root / "tiny.toml").write_text(TINY_TOML)
    (root / "other.toml").write_text(OTHER_TOML)
    return root


@pytest.fixture(scope="module")
def reference(configs, tmp_path_factory):
    """An uninterrupted run of the tiny config."""
    out = tmp_path_factory.mktemp("reference") / "run"
    assert main(_train_argv(configs / "tiny.toml", out)) == 0
    return out


@contextlib.contextmanager
def _tmpfs(path: Path, options: str):
    """A tmpfs mounted on ``path`` for the ``with`` block; skips the test if not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    got = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if got.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {got.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def _remount(path: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(path)], check=True)


def test_read_only_folder_is_a_one_line_error_and_the_rerun_resumes(
    configs, reference, tmp_path, capsys
):
    # root ignores chmod, so the folder is a read-only file system
    with _tmpfs(tmp_path / "mnt", "ro,size=4m") as mnt:
        assert main(_train_argv(configs / "tiny.toml", mnt / "run")) == 2
        _one_line_error(capsys, mnt / "run", "Read-only file system", "writable --out")
        _remount(mnt, "rw")
        assert main(_train_argv(configs / "tiny.toml", mnt / "run")) == 0
        _same_run(mnt / "run", reference)


def test_full_disk_keeps_every_good_file_and_the_rerun_resumes(
    configs, reference, tmp_path, capsys
):
    with _tmpfs(tmp_path / "mnt", "size=48k") as mnt:
        run = mnt / "run"
        assert main(_train_argv(configs / "tiny.toml", run)) == 2
        line = _one_line_error(capsys, run, "disk full", "rerun")
        assert "RuntimeError" not in line and "inline_container" not in line
        assert not list(run.rglob("*.tmp"))  # no partial file left, none renamed into place
        done = sorted((run / "checkpoints").glob("*.pt"))
        for ckpt in done:  # every checkpoint that exists is a complete one
            name = ckpt.relative_to(run)
            assert ckpt.read_bytes() == (reference / name).read_bytes(), name
        _remount(mnt, "size=4m")
        assert main(_train_argv(configs / "tiny.toml", run)) == 0
        _same_run(run, reference)


HOLDER = """
import sys, time
from v2xplatoon.runs.folder import claim_folder
from v2xplatoon.runs.spec import load_spec
with claim_folder(sys.argv[1], "train", {"config": load_spec(sys.argv[2]).to_dict()}, False):
    print("holding", flush=True)
    time.sleep(600)
"""
"""A second process that holds a run folder the way ``v2xplatoon train`` does."""


def test_a_second_writer_is_refused_and_a_crashed_holder_releases_the_folder(
    configs, reference, tmp_path, capsys
):
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(run), str(configs / "tiny.toml")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "holding", holder.stderr.read()
        assert main(_train_argv(configs / "tiny.toml", run)) == 2
        _one_line_error(capsys, run, f"pid {holder.pid}", "another v2xplatoon command")
        assert not (run / "config.json").exists()  # the refused writer wrote nothing
    finally:
        holder.kill()  # a crash: the kernel drops its lock
        holder.wait()
    assert main(_train_argv(configs / "tiny.toml", run)) == 0
    _same_run(run, reference)


def _unfinished_copy(reference: Path, dest: Path) -> Path:
    """``reference`` as an interrupted run: checkpoints, config and metrics, nothing after."""
    shutil.copytree(reference, dest)
    for name in ("job.json", "eval.json", "eval_returns.csv"):
        (dest / name).unlink()
    shutil.rmtree(dest / "policies")
    return dest


def test_corrupt_checkpoint_names_its_path_and_deleting_it_resumes(
    configs, reference, tmp_path, capsys
):
    run = _unfinished_copy(reference, tmp_path / "run")
    bad = run / "checkpoints" / "step_001.pt"
    bad.write_bytes(os.urandom(600))
    assert main(_train_argv(configs / "tiny.toml", run)) == 2
    _one_line_error(capsys, bad, "corrupt", "delete it")
    bad.unlink()  # as the message advises
    assert main(_train_argv(configs / "tiny.toml", run)) == 0
    _same_run(run, reference)


def test_corrupt_policy_names_its_path(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    bad = run / "policies" / "P3_seed0.pt"
    bad.write_bytes(os.urandom(600))
    assert main(["evaluate", str(run), "--episodes", "2"]) == 2
    _one_line_error(capsys, bad, "corrupt", "delete it")


def test_foreign_checkpoint_is_a_one_line_error(configs, reference, tmp_path, capsys):
    other = tmp_path / "other"
    assert main(_train_argv(configs / "other.toml", other)) == 0
    capsys.readouterr()
    run = _unfinished_copy(reference, tmp_path / "run")
    shutil.copy(other / "checkpoints" / "step_002.pt", run / "checkpoints" / "step_002.pt")
    assert main(_train_argv(configs / "tiny.toml", run)) == 2
    _one_line_error(capsys, "checkpoint", "delete it")


# --- folders that cannot mix ----------------------------------------------------------------


def _reproduce_argv(experiment, out, preset="smoke"):
    return ["reproduce", experiment, "--preset", preset, "--out", str(out), "--quiet"]


def test_a_reproduction_into_a_train_folder_is_refused(reference, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    before = sorted(p.name for p in run.iterdir())
    assert main(_reproduce_argv("platoon", run)) == 2
    _one_line_error(capsys, run, "written by `v2xplatoon train`")
    (run / ".folder.json").unlink()  # a train folder from before the marker existed
    assert main(_reproduce_argv("platoon", run)) == 2
    _one_line_error(capsys, run, "holds the files of `v2xplatoon train`")
    assert sorted(p.name for p in run.iterdir()) == sorted(set(before) - {".folder.json"})


@pytest.mark.parametrize(
    "run_name,argv_of,maker",
    [
        ("vehicle1_P4", lambda out, cfg: _reproduce_argv("two-vehicle", out), "reproduce platoon"),
        ("P1-P2-P3_seeds0-1", lambda out, cfg: _train_argv(cfg, out), "reproduce two-vehicle"),
        ("ablation-base", lambda out, cfg: _reproduce_argv("platoon", out), "reproduce platoon-"),
    ],
)
def test_an_unmarked_results_folder_of_another_command_is_refused(
    configs, tmp_path, capsys, run_name, argv_of, maker
):
    out = tmp_path / "results"
    (out / "runs" / run_name).mkdir(parents=True)
    assert main(argv_of(out, configs / "tiny.toml")) == 2
    _one_line_error(capsys, out, f"holds the files of `v2xplatoon {maker}")
    assert not (out / ".folder.json").exists()


def test_other_settings_into_a_reproduction_folder_are_refused(tmp_path, capsys):
    from v2xplatoon.runs.folder import claim_folder

    out = tmp_path / "results"
    with claim_folder(out, "reproduce two-vehicle", {"preset": "smoke", "set": {}}):
        pass
    assert main(_reproduce_argv("two-vehicle", out, preset="quick")) == 2
    _one_line_error(capsys, out, "other settings", "preset 'smoke' (now 'quick')")
    assert main([*_reproduce_argv("two-vehicle", out), "--set", "dtype=bfloat16"]) == 2
    _one_line_error(capsys, out, "other settings", "set {}")


def test_unmarked_folders_of_the_same_command_are_adopted(configs, reference, tmp_path, capsys):
    from v2xplatoon.runs.folder import FOLDER_MARKER, claim_folder

    # the layout a `reproduce paper-learner` run has before its first table
    out = tmp_path / "paper-learner"
    (out / "runs" / "vehicle4_P4-P5_lqr_s0-4" / "checkpoints").mkdir(parents=True)
    settings = {"preset": "paper", "set": {}}
    with claim_folder(out, "reproduce paper-learner", settings):
        pass
    marker = json.loads((out / FOLDER_MARKER).read_text())
    assert marker == {"command": "reproduce paper-learner", "settings": settings}
    # a finished train folder from before the marker resumes (nothing to train) and is marked
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    (run / FOLDER_MARKER).unlink()
    assert main(_train_argv(configs / "tiny.toml", run)) == 0
    assert "P3_seed0: performance" in capsys.readouterr().out
    _same_run(run, reference)
