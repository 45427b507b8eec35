"""studies/: every study folder says its question, command and answer, the paths its pages
name exist, and every study script parses its command line and runs on tiny inputs."""

import importlib.util
import json
import re
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
FOLDERS = sorted(p for p in STUDIES.iterdir() if p.is_dir())
SCRIPTS = sorted(STUDIES.glob("*/*.py"))
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *STUDIES.glob("*/README.md")]


def _load(path: Path, monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """Import a study script as ``python studies/.../x.py`` would (its folder on the path)."""
    monkeypatch.syspath_prepend(str(path.parent))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, path.stem, module)
    spec.loader.exec_module(module)
    return module


def test_the_studies_are_the_probe_folders_and_the_adaptive_budget():
    assert [p.name for p in FOLDERS] == [
        "adaptive-budget",
        "channel-probes",
        "leader-memory-probes",
        "paper-learner-probes",
        "platoon-probes",
        "safety",
        "two-vehicle-probes",
    ]
    assert len(list((STUDIES / "platoon-probes").glob("*.toml"))) == 81
    assert {p.name for p in SCRIPTS} == {
        "v1_gains.py",
        "v1_bias.py",
        "p6_sensitivity.py",
        "paired_seeds.py",
        "compare.py",
        "cost_by_time.py",
        "latch_grid.py",
        "diagnose.py",
        "values.py",
        "segments_heldout.py",
    }


def test_docs_results_holds_no_hand_made_probe():
    results = ROOT / "docs" / "results"
    assert not (results / "platoon-probes").exists()
    hand_made = [*results.rglob("*.toml"), *results.rglob("*.py")]
    assert hand_made == []


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_each_study_says_its_question_command_answer_and_seed(folder):
    text = (folder / "README.md").read_text()
    for part in ("**Question.**", "**How to run.**", "**Answer.**", "**Seeds.**"):
        assert part in text, f"{folder.name}/README.md lacks {part}"
    assert "VALIDATION_SEED" in text and "TEST_SEED" in text
    assert f"studies/{folder.name}/" in text  # the commands name the folder's own files


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_studies_path_a_page_names_exists(page):
    names = {n.rstrip(".") for n in re.findall(r"studies/[\w.*-]+(?:/[\w.*-]+)?", page.read_text())}
    missing = sorted(n for n in names if not any(ROOT.glob(n)))  # a name may be a glob
    assert missing == [], f"{page.name} names studies paths that do not exist: {missing}"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_each_script_prints_its_usage(script, monkeypatch, capsys):
    module = _load(script, monkeypatch)
    with pytest.raises(SystemExit) as stop:
        module.main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ") and module.__doc__.splitlines()[0][:30] in " ".join(
        out.split()
    )


def _eval_folder(folder: Path, returns: dict[tuple[str, int], float]) -> str:
    folder.mkdir()
    rows = {
        f"{s}_seed{seed}": {"ssdp": s, "seed": seed, "mean": r} for (s, seed), r in returns.items()
    }
    (folder / "eval.json").write_text(json.dumps(rows))
    return str(folder)


def test_paired_seeds_pairs_members_by_ssdp_and_seed(tmp_path, monkeypatch, capsys):
    module = _load(STUDIES / "two-vehicle-probes" / "paired_seeds.py", monkeypatch)
    old = {("P1", s): -2.0 - 0.01 * s for s in range(4)}
    new = {k: v + 0.1 + 0.001 * k[1] for k, v in old.items()}
    # two folders on the new side, pooled; a member only one side has is ignored
    a = _eval_folder(tmp_path / "a", {k: new[k] for k in [("P1", 0), ("P1", 1)]})
    b = _eval_folder(tmp_path / "b", {**{k: new[k] for k in [("P1", 2), ("P1", 3)]}, ("P2", 0): 0})
    c = _eval_folder(tmp_path / "c", old)
    module.main([f"{a},{b}", c, "--reference", "-2.0"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("reference -2.0000")
    assert len(lines) == 4 and lines[3].startswith("| P1 | 0-3 | ")
    cells = [c.strip() for c in lines[3].split("|")[1:-1]]
    assert float(cells[2]) == pytest.approx(np.mean(list(new.values())), abs=5e-5)
    assert float(cells[4]) == pytest.approx(np.mean(list(old.values())), abs=5e-5)
    assert cells[6].startswith("+0.1015")  # mean of 0.1 + 0.001 * seed over seeds 0..3


def test_paired_seeds_reads_the_published_table3(monkeypatch):
    module = _load(STUDIES / "two-vehicle-probes" / "paired_seeds.py", monkeypatch)
    assert module.TABLE == ROOT / "docs" / "results" / "two-vehicle" / "table3.csv"
    assert -3.0 < module.lqr_reference() < -1.0


def test_adaptive_compare_pairs_members_and_sums_updates(tmp_path, monkeypatch, capsys):
    module = _load(STUDIES / "adaptive-budget" / "compare.py", monkeypatch)
    fixed = {("P1", s): -2.0 - 0.01 * s for s in range(3)}
    adaptive = {k: v + 0.02 for k, v in fixed.items()}
    folders = {}
    for name, rets, used in (("a", adaptive, 30), ("f", fixed, None)):
        folder = Path(_eval_folder(tmp_path / name, rets))
        head = "k,member,ssdp,seed,episodes,seconds" + (",updates" if used else "")
        rows = [
            f"{k},{s},P1,{s},50,{1.0 + k}" + (f",{used + k}" if used else "")
            for k in range(2)
            for s in range(3)
        ]
        (folder / "metrics.csv").write_text("\n".join([head, *rows]) + "\n")
        folders[name] = str(folder)
    module.main([folders["a"], folders["f"], "--reference", "P2=-1.0", "--reference", "-1.9"])
    lines = capsys.readouterr().out.splitlines()
    row = next(line for line in lines if line.startswith("| P1 |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[1] == "0,1,2" and cells[2] == "61" and cells[3] == "100"  # 30 + 31, 2 x 50
    assert cells[4] == "-1.9000"  # P1 has no reference of its own
    assert cells[9].startswith("+0.0200")
    assert lines[-1].startswith("updates: 183 adaptive, 300 fixed (0.61x)")
    assert "training seconds: 3 adaptive, 3 fixed" in lines[-1]


TINY_TRAINING = """eval_episodes = 4
convergence_episodes = 2
[fhddpg]
episodes_per_step = 2
actor_hidden = [4, 4]
critic_hidden = [4, 4]
batch_size = 4
eval_every = 1000
"""
"""The tiny runs' evaluation and FH-DDPG settings (their ``[fhddpg]`` table left open)."""

TINY_RUN = (
    """scenario = "platoon"
vehicle = {vehicle}
ssdps = ["{ssdp}"]
seeds = [0]
"""
    + TINY_TRAINING
)


def _tiny_run(tmp_path: Path, vehicle: int, ssdp: str) -> Path:
    """A one-member run at the paper's horizon (the scripts read steps up to 90)."""
    from v2xplatoon.cli import main as cli

    config = tmp_path / f"v{vehicle}.toml"
    config.write_text(TINY_RUN.format(vehicle=vehicle, ssdp=ssdp))
    out = tmp_path / f"v{vehicle}-{ssdp}"
    cli(["train", "--config", str(config), "--out", str(out), "--quiet"])
    return out


@pytest.mark.slow
def test_the_vehicle1_scripts_run_on_a_tiny_run(tmp_path, monkeypatch, capsys):
    run = str(_tiny_run(tmp_path, 1, "P4"))
    capsys.readouterr()
    _load(STUDIES / "platoon-probes" / "v1_gains.py", monkeypatch).main([run])
    gains = capsys.readouterr().out.splitlines()
    assert gains[0].startswith("clipped LQR(P4): -0.07") and "[ 2.79" in gains[0]
    assert len(gains) == 2 and gains[1].startswith("P4 seed 0: ")
    _load(STUDIES / "platoon-probes" / "v1_bias.py", monkeypatch).main([run])
    bias = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in bias[:3]] == [
        "seed 0 pass 1",
        "seed 0 pass 2",
        "seed 0 pass 2 std, steps 6-35",
    ]
    assert len(bias[0].split(":")[1].split()) == 20  # every second step 0..38
    assert [line.split(":")[0] for line in bias[3:]] == [
        f"seed 0 step {k}" for k in (5, 10, 20, 30, 45)
    ]


@pytest.mark.slow
def test_p6_sensitivity_runs_on_a_tiny_run(tmp_path, monkeypatch, capsys):
    run = str(_tiny_run(tmp_path, 4, "P6"))
    capsys.readouterr()
    _load(STUDIES / "platoon-probes" / "p6_sensitivity.py", monkeypatch).main([run, "P6"])
    lines = capsys.readouterr().out.splitlines()
    header = [c.strip() for c in lines[0].split("|")[1:-1]]
    assert header[0] == "actor" and "5e_p" in header
    assert lines[2].startswith("| lqr-full | ") and lines[3].startswith("| seed 0 | ")
    # the optimum ignores the follower behind: zero response to vehicle 5's inputs
    optimum = dict(zip(header[1:], (float(c) for c in lines[2].split("|")[2:-1]), strict=True))
    assert all(abs(v) < 1e-6 for name, v in optimum.items() if name.startswith("5"))
    assert [line.split("|")[2].strip() for line in lines[-3:]] == ["90", "50", "0"]


def _package_uses(path: Path) -> list[tuple[str, str, bool]]:
    """``(module, name, read)`` of every package name a script imports or takes off a package
    module (``update.block_rows``), submodules as ``(package, submodule)``; ``read`` is false
    where the script patches the name (``trainer.record_rollouts = ...``, the name as the
    module that calls it looks it up)."""
    import ast

    tree = ast.parse(path.read_text())
    uses, aliases = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("v2xplatoon"):
            for a in node.names:
                uses.append((node.module, a.name, True))
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("v2xplatoon"):
                    aliases[a.asname or a.name] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if node.value.id in aliases:
                read = not isinstance(node.ctx, ast.Store)
                uses.append((aliases[node.value.id], node.attr, read))
    return uses


OUTSIDE = [*sorted((ROOT / "benchmarks").glob("*.py")), *SCRIPTS]


@pytest.mark.parametrize("script", OUTSIDE, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_scripts_outside_the_package_use_only_its_public_names(script):
    import importlib

    private = []
    for module_name, name, read in _package_uses(script):
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError:  # an alias of a class or function: check its attribute
            continue
        if importlib.util.find_spec(f"{module_name}.{name}") if hasattr(module, "__path__") else 0:
            continue  # a submodule
        public = getattr(module, "__all__", None)
        if name.startswith("_") or (read and public is not None and name not in public):
            private.append(f"{module_name}.{name}")
    assert private == [], f"{script.name} uses names outside the package's __all__: {private}"


def test_no_study_uses_the_test_seed():
    """Studies make choices, so their scripts and configs evaluate on the validation seed only
    (docs/seeds.md; their READMEs may name the rule)."""
    from v2xplatoon.seeds import TEST_SEED

    root = Path(__file__).resolve().parents[1] / "studies"
    users = [
        str(p.relative_to(root))
        for p in sorted(root.rglob("*"))
        if p.suffix in (".py", ".toml")
        and ("TEST_SEED" in p.read_text() or str(TEST_SEED) in p.read_text())
    ]
    assert not users, f"studies that name the test seed: {users}"


TINY_SEGMENTS_RUN = (
    """scenario = "two-vehicle"
ssdps = ["P1", "P2"]
seeds = [0, 1]
"""
    + TINY_TRAINING
    + """lr_actor = {lr}
[leader]
model = "segments"
cycles = ["udds", "hwfet"]
"""
)


@pytest.mark.slow
def test_segments_heldout_pairs_two_runs_on_the_held_out_cycles(tmp_path, monkeypatch, capsys):
    from v2xplatoon.cli import main as cli

    runs = []
    for name, lr in (("a", 1e-4), ("b", 1e-3)):
        config = tmp_path / f"{name}.toml"
        config.write_text(TINY_SEGMENTS_RUN.format(lr=lr))
        runs.append(str(tmp_path / name))
        cli(["train", "--config", str(config), "--out", runs[-1], "--quiet"])
    capsys.readouterr()
    script = _load(STUDIES / "leader-memory-probes" / "segments_heldout.py", monkeypatch)
    script.main([*runs, "--fit-episodes", "20"])
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["P1", "P2"]
    assert all(line.endswith("over 2 seeds") for line in lines)
    # the members are re-scored behind the held-out cycles, not read from eval.json
    held_out = script.held_out_returns(Path(runs[0]))[1]
    trained_on = json.loads((Path(runs[0]) / "eval.json").read_text())
    assert sorted(held_out) == [("P1", 0), ("P1", 1), ("P2", 0), ("P2", 1)]
    assert held_out[("P1", 0)] != next(
        r["mean"] for r in trained_on.values() if (r["ssdp"], r["seed"]) == ("P1", 0)
    )
