"""H-infinity string stability of linear platoons (docs/references.md §11): a known transfer
function's norm, CACC against its closed form, ACC at a known string-stable and unstable
headway, the frequency response against a simulated sinusoid, and the CLI."""

import csv
import json
import math

import numpy as np
import pytest

from markdown_tables import table_problems
from v2xplatoon.cli import main
from v2xplatoon.control.cacc import PLOEG_2011, cacc_controller, string_stability_peak
from v2xplatoon.control.fallback import acc_controller
from v2xplatoon.control.lqr import default_controllers, lqr_controller
from v2xplatoon.control.mpc import mpc_controller
from v2xplatoon.control.string_stability import (
    frequency_grid,
    hinf_norm,
    linear_hinf,
    platoon_response,
    string_stability,
)
from v2xplatoon.sim.params import paper_platoon
from v2xplatoon.sim.rollout import rollout


@pytest.mark.parametrize("r2", [0.3, 0.81])
def test_norm_of_a_known_transfer_function(r2):
    """G(z) = 1 / (z^2 + r^2) peaks at 1 / (1 - r^2) where z^2 = -1, i.e. w = pi / (2T)."""
    dt = 0.1

    def mag(w):
        return np.abs(1.0 / (np.exp(2j * w * dt) + r2))

    grid = frequency_grid(dt, 200)  # coarse: the refinement finds the peak
    peak, w = hinf_norm(mag, grid)
    assert peak == pytest.approx(1.0 / (1.0 - r2), rel=1e-9)
    assert w == pytest.approx(math.pi / (2 * dt), rel=1e-4)
    coarse, _ = hinf_norm(mag, grid, refine=False)
    assert coarse <= peak


def _homogeneous(tau=0.3, h=0.3, **kw):
    return paper_platoon(driveline_tau=(tau,) * 6, time_gap=(h,) * 6, **kw)


def test_cacc_matches_its_closed_form_and_the_ratios_agree_when_homogeneous():
    p = paper_platoon()
    cacc = {j: cacc_controller(p, j, "P4") for j in range(1, 6)}
    res = string_stability(p, cacc, "u")
    closed = [string_stability_peak(p, j, discrete=True)[0] for j in range(1, 6)]
    np.testing.assert_allclose(res.peaks, closed, rtol=1e-9)
    q = _homogeneous()
    cacc = {j: cacc_controller(q, j, "P4") for j in range(1, 6)}
    u = string_stability(q, cacc, "u").peaks
    e = string_stability(q, cacc, "e_p").peaks
    a = string_stability(q, cacc, "acc").peaks
    np.testing.assert_allclose(e, u[1:], rtol=1e-9)
    np.testing.assert_allclose(a, u, rtol=1e-9)


def test_acc_string_stable_above_the_known_headway_and_unstable_below():
    """CACC without feed-forward (ACC, P1) on a homogeneous platoon: at low frequencies
    |Gamma(jw)|^2 = 1 - (k_p^2 h^2 - 2 k_p) w^2 / k_p^2 + O(w^4), so string stability needs
    h >= sqrt(2 / k_p) (sqrt(10) s for k_p = 0.2)."""
    h_known = math.sqrt(2 / PLOEG_2011.k_p)
    for h, stable in ((1.2 * h_known, True), (0.8 * h_known, False)):
        p = _homogeneous(h=h)
        res = string_stability(p, {j: acc_controller(p, j) for j in range(1, 6)})
        assert res.string_stable == (stable,) * 4, (h, res.peaks)
        assert res.spectral_radius < 1.0
        if not stable:  # the violation is at low frequency, as the expansion says
            assert max(res.peak_omega) < 1.0


def test_cacc_with_zero_headway_passes_errors_on_unchanged():
    """h = 0, equal lags, k_ff = 1: Gamma = (K G + s^2) / (s^2 + K G) = 1 at every frequency."""
    p = _homogeneous(h=0.0)
    res = string_stability(p, {j: cacc_controller(p, j, "P4") for j in range(1, 6)}, "u")
    np.testing.assert_allclose(res.magnitude, 1.0, rtol=1e-9)
    assert res.string_stable == (True,) * 5


def test_frequency_response_is_the_simulated_sinusoid():
    """A platoon at rest driven by a small leader sinusoid: once the transient has decayed,
    the amplitude of e_p,i is |H_i(e^{jwT})| and the ratio |Gamma_i|."""
    p = paper_platoon(horizon=1500, initial_error=(0.0, 0.0, 0.0))
    ctrls = {j: cacc_controller(p, j, "P4") for j in range(1, 6)}
    w = 2 * math.pi * 0.4  # [rad/s]
    k = np.arange(p.horizon)
    lead = 0.05 * np.sin(w * k * p.dt)[None]
    traj = rollout(p, ctrls, lead)
    assert np.abs(traj.inputs).max() < p.u_max  # nothing clipped: the loop is linear
    tail = traj.spacing_error[-400:, 0, :]  # (400, N), whole periods not needed for a max
    resp, radius = platoon_response(p, ctrls, np.array([w]))
    assert radius < 0.98
    amp = 0.05 * np.abs(resp[0, 1:])
    np.testing.assert_allclose(np.abs(tail[:, 1:]).max(axis=0), amp, rtol=2e-3)


def test_lqr_default_step_is_the_infinite_horizon_gain_and_steps_are_checked():
    p = paper_platoon()
    ctrls = default_controllers(p)
    first = string_stability(p, ctrls)
    assert first.step == 0 and first.vehicles == (2, 3, 4, 5)
    assert all(np.isfinite(first.peaks)) and first.spectral_radius < 1
    with pytest.raises(ValueError, match=r"step: must be an integer in 0..99"):
        string_stability(p, ctrls, step=100)
    with pytest.raises(ValueError, match="vehicles: 1 has no predecessor e_p"):
        string_stability(p, ctrls, vehicles=[1])
    with pytest.raises(ValueError, match="quantity"):
        string_stability(p, ctrls, quantity="e_v")


def test_linear_hinf_only_for_linear_platoons():
    p = paper_platoon()
    ctrls = default_controllers(p, skip=4)
    assert linear_hinf(p, {**ctrls, 4: mpc_controller(p, 4, "P4")}) is None
    hinf = linear_hinf(p, {**ctrls, 4: lqr_controller(p, 4, "P4")})
    assert hinf is not None and len(hinf) == 4


def test_cli_analyze_writes_csv_json_markdown_and_figure(tmp_path, capsys):
    assert (
        main(["analyze", "string-stability", "--controller", "cacc", "--out", str(tmp_path)]) == 0
    )
    text = capsys.readouterr().out
    assert "| vehicle i |" in text and table_problems(text) == []
    rows = list(csv.DictReader(open(tmp_path / "string_stability_hinf.csv")))
    assert [int(r["vehicle"]) for r in rows] == [2, 3, 4, 5]
    data = json.loads((tmp_path / "string_stability_hinf.json").read_text())
    assert [v["hinf"] for v in data["vehicles"]] == pytest.approx([float(r["hinf"]) for r in rows])
    assert (tmp_path / "fig_string_stability.png").stat().st_size > 0
    assert table_problems((tmp_path / "string_stability_hinf.md").read_text()) == []


def test_cli_analyze_json_and_errors(capsys):
    argv = ["analyze", "string-stability", "--controller", "optimal-linear", "--vehicle", "4"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["step"] == 50 and out["vehicle"] == 4  # K // 2 for time-varying gains
    assert main(["analyze", "string-stability", "--controller", "mpc"]) == 2
    assert "controller: 'mpc' is not linear" in capsys.readouterr().err
    assert main(["analyze", "value-of-information"]) == 2
    assert "dir: value-of-information needs" in capsys.readouterr().err


def test_evaluate_prints_the_norm_beside_the_l2_ratios(capsys):
    argv = ["evaluate", "--scenario", "platoon", "--episodes", "4"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["string_stability_hinf"]) == len(out["spacing_amplification"]) == 4
    assert main(argv) == 0
    assert "H-infinity norm of E_p,i / E_p,i-1" in capsys.readouterr().out
    assert main([*argv, "--json", "--controller", "mpc"]) == 0
    assert "string_stability_hinf" not in json.loads(capsys.readouterr().out)
    assert main([*argv, "--json", "--channel", "loss=0.2"]) == 0
    assert "string_stability_hinf" not in json.loads(capsys.readouterr().out)
