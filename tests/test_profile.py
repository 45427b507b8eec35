"""The timers of benchmarks/profile_reproduction.py charge nested calls exclusively."""

import importlib.util
import sys
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location(
    "profile_reproduction", Path(__file__).parents[1] / "benchmarks" / "profile_reproduction.py"
)
assert spec is not None and spec.loader is not None
prof = importlib.util.module_from_spec(spec)
spec.loader.exec_module(prof)


def test_nested_calls_and_iterators_are_charged_to_their_own_category(monkeypatch):
    clock = iter(float(t) for t in range(100))
    monkeypatch.setattr(prof.time, "perf_counter", lambda: next(clock))
    timers = prof.Timers()
    inner = timers.wrap("inner", lambda: None)  # enter t, leave t+1: 1 s

    def outer():
        inner()
        inner()

    timers.wrap("outer", outer)()  # enter 0; inners 1-2, 3-4; leave 5: 5 s, 2 of them inner
    assert timers.seconds == {"inner": 2.0, "outer": 3.0}
    assert timers.calls == {"inner": 2, "outer": 1}

    gen = timers.wrap_iterator("items", lambda: iter([1, 2]))
    assert list(gen()) == [1, 2]  # three nexts (the last one stops): 1 s each
    assert timers.seconds["items"] == 3.0 and timers.calls["items"] == 3


def _patched(monkeypatch) -> None:
    """Let monkeypatch restore every function :func:`instrument` replaces."""
    from v2xplatoon.fhddpg import ddpg, sampling, starts, trainer, update
    from v2xplatoon.sim import evaluation

    targets = [
        (update.EnsembleUpdate, "update"),
        (sampling.Sampler, "episodes"),
        (sampling.Sampler, "target_batch"),
        (trainer, "record_rollouts"),
        (starts, "record_rollouts"),
        (evaluation, "evaluate"),
        (ddpg, "train_ddpg"),
    ]
    for owner, name in targets:  # monkeypatch restores every one after the test
        monkeypatch.setattr(owner, name, getattr(owner, name))


def test_instrument_patches_functions_that_exist(monkeypatch):
    """A renamed function fails here, not an hour into a profile run."""
    from v2xplatoon.fhddpg import starts, trainer

    _patched(monkeypatch)
    timers = prof.Timers()
    prof.instrument(timers)
    assert trainer.record_rollouts is not starts.record_rollouts


def test_train_profiles_one_config(tmp_path, monkeypatch, capsys):
    _patched(monkeypatch)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        'scenario = "two-vehicle"\nssdps = ["P1"]\nseeds = [0]\neval_episodes = 4\n'
        "convergence_episodes = 2\n[params]\nhorizon = 4\n[fhddpg]\nepisodes_per_step = 3\n"
        'actor_hidden = [8]\ncritic_hidden = [8]\nbatch_size = 8\nsampling = "fresh"\n'
        "eval_every = 3\n"
    )
    monkeypatch.setattr(sys, "argv", ["profile", "train", "--config", str(cfg)])
    prof.main()
    out = capsys.readouterr().out
    assert f"train {cfg}:" in out and "| updates |" in out and "| rest |" in out
    monkeypatch.setattr(sys, "argv", ["profile", "train"])
    with pytest.raises(SystemExit):
        prof.main()
