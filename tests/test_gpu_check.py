"""benchmarks/gpu_check.py, the prepared CUDA check, runs end to end (on the CPU here)."""

import importlib
import sys
from pathlib import Path

BENCH = Path(__file__).parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))  # gpu_check imports its neighbours as the scripts do
gpu_check = importlib.import_module("gpu_check")


def test_the_cpu_run_agrees_with_itself_and_reports_every_part(capsys):
    assert gpu_check.main(["--device", "cpu", "--tiny"]) == 0
    out = capsys.readouterr().out
    assert "| plain | 0.00e+00 |" in out  # the same device: the same floats
    assert "| both distinct-state options | 0.00e+00 |" in out
    assert out.count("| platoon quick | 5 |") == 2  # float32 and bfloat16
    assert "projected per table" in out
    assert "--set device=cpu: ok" in out


def test_without_cuda_it_says_so(monkeypatch, capsys):
    monkeypatch.setattr(gpu_check.torch.cuda, "is_available", lambda: False)
    assert gpu_check.main([]) == 2
    assert "no CUDA device" in capsys.readouterr().out
