"""Tables in the paper's layout with paired differences."""

import numpy as np

from markdown_tables import table_problems
from v2xplatoon.experiments.paper import TABLE3
from v2xplatoon.experiments.tables import build_table


def test_table_rows_statistics_and_paired_differences():
    rng = np.random.default_rng(0)
    base = rng.normal(-1.85, 0.2, size=200)  # common episodes
    drl = {
        s: base[None, :] + off + rng.normal(0, 0.01, size=(5, 1))
        for s, off in (("P1", -0.06), ("P2", -0.03), ("P3", -0.02))
    }
    refs = {"LQR": base + 0.01, "LQR-P1": base}
    t = build_table(
        "T3", drl, refs, TABLE3, pairs=[("P3", "P2", "LQR", "LQR-P1")], gap_reference="LQR"
    )
    rows = {r["name"]: r for r in t.rows()}
    p3 = drl["P3"].mean(axis=1)
    assert rows["P3"]["average"] == np.float64(p3.mean())
    assert rows["P3"]["std_error"] == np.float64(p3.std(ddof=1))
    assert rows["P3"]["paper_average"] == -1.8842
    assert abs(rows["P3"]["gap_pct"] - 100 * (0.03 / 1.84)) < 0.5
    assert t.ranking()[0] == "P3"
    comp = t.comparisons[0]
    assert comp.drl.low < comp.drl.mean < comp.drl.high
    assert abs(comp.drl_episodes.mean - 0.01) < 0.02 and comp.reference.mean > 0
    md = t.markdown(("P3", "P2", "P1"))
    assert "| P3 |" in md and "Ranking by average (paper): P3 > P2 > P1" in md
    assert table_problems(md) == []
