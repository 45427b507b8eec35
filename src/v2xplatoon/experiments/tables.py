"""Performance tables in the paper's layout, with references and paired differences.

Inputs are per-episode returns on one common test set: ``(runs, episodes)``
for each trained SSDP and ``(episodes,)`` for each reference controller.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2xplatoon.experiments.paper import COLUMNS
from v2xplatoon.stats import Interval, mean_interval, paired_difference

__all__ = ["PerformanceTable", "build_table", "Comparison"]

Array = NDArray[np.float64]

PAIRED_HEADER = (
    "difference",
    "FH-DDPG across runs",
    "FH-DDPG across episodes",
    "reference",
    "reference across episodes",
)


@dataclass(frozen=True)
class Comparison:
    """A paired difference ``a - b`` for DRL runs and, beside it, for the references."""

    label: str
    drl: Interval | None
    """Across runs: t-interval of the per-run differences (run r of a vs run r of b)."""
    drl_episodes: Interval | None
    """Across common test episodes of the run-averaged returns (ignores seed spread)."""
    reference: Interval | None
    """The same difference under the reference controllers, across test episodes."""
    reference_label: str = ""


@dataclass(frozen=True)
class PerformanceTable:
    """One table: trained SSDP rows, reference rows, paired comparisons."""

    title: str
    drl: dict[str, Array]
    """SSDP -> per-run performance ``(runs,)``."""
    references: dict[str, float]
    """Reference name -> performance."""
    paper: Mapping[str, Sequence[float]]
    comparisons: list[Comparison] = field(default_factory=list)
    gap_reference: str | None = None
    """Reference whose performance defines ``gap_pct`` (relative gap of each average)."""
    notes: list[str] = field(default_factory=list)

    def rows(self) -> list[dict[str, Any]]:
        """CSV rows: one per SSDP, one per reference; paper figures as extra columns."""
        out: list[dict[str, Any]] = []
        ref = self.references.get(self.gap_reference or "", None)
        for name, runs in self.drl.items():
            kind = "DDPG" if name.startswith("DDPG") else "FH-DDPG"
            row: dict[str, Any] = {"name": name, "kind": kind}
            for r in range(5):
                row[f"run{r + 1}"] = float(runs[r]) if r < runs.size else ""
            row.update(
                max=float(runs.max()),
                average=float(runs.mean()),
                std_error=float(runs.std(ddof=1)) if runs.size > 1 else 0.0,
                runs=int(runs.size),
            )
            if ref is not None:
                row["gap_pct"] = 100.0 * (ref - runs.mean()) / abs(ref)
            for key, value in zip(COLUMNS, self.paper.get(name, ()), strict=False):
                row[f"paper_{key}"] = value
            out.append(row)
        for name, value in self.references.items():
            row = {
                "name": name,
                "kind": "reference",
                "max": value,
                "average": value,
                "std_error": 0.0,
                "runs": 1,
            }
            if ref is not None:
                row["gap_pct"] = 100.0 * (ref - value) / abs(ref)
            out.append(row)
        return out

    @property
    def columns(self) -> list[str]:
        """CSV header."""
        return (
            ["name", "kind"]
            + [f"run{r}" for r in range(1, 6)]
            + ["max", "average", "std_error", "runs", "gap_pct"]
            + [f"paper_{c}" for c in COLUMNS]
        )

    def ranking(self) -> list[str]:
        """Trained SSDPs by average, best first."""
        return sorted(self.drl, key=lambda s: -float(self.drl[s].mean()))

    def markdown(self, paper_ranking: Sequence[str] = ()) -> str:
        """The table, the ranking and the paired comparisons as Markdown."""
        header = ["SSDP", *(f"Run {r}" for r in range(1, 6)), "Max", "Average", "Std Error"]
        header += [f"gap to {self.gap_reference or '-'}", "paper Average", "paper Std Error"]
        lines = [
            f"### {self.title}",
            "",
            _row(header),
            _delimiter(["---"] + ["---:"] * (len(header) - 1)),
        ]
        for row in self.rows():
            gap = f"{row['gap_pct']:.2f} %" if "gap_pct" in row else ""
            lines.append(
                _row(
                    [row["name"], *(_f(row.get(f"run{r}")) for r in range(1, 6))]
                    + [_f(row["max"]), _f(row["average"]), _f(row["std_error"]), gap]
                    + [_f(row.get("paper_average")), _f(row.get("paper_std_error"))]
                )
            )
        lines += [
            "",
            "Std Error = sample standard deviation across runs (ddof = 1), as the "
            "paper's column (see `experiments/paper.py` for its one exception).",
        ]
        lines += [f"Ranking by average (ours): {' > '.join(self.ranking())}."]
        if paper_ranking:
            lines.append(f"Ranking by average (paper): {' > '.join(paper_ranking)}.")
        if self.comparisons:
            lines += [
                "",
                "Paired differences on common test episodes (95 % CI):",
                "",
                _row(PAIRED_HEADER),
                _delimiter(["---"] * len(PAIRED_HEADER)),
            ]
            for c in self.comparisons:
                cells = [c.label, _i(c.drl), _i(c.drl_episodes), c.reference_label, _i(c.reference)]
                lines.append(_row(cells))
        lines += [""] + self.notes
        return "\n".join(lines).rstrip() + "\n"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """Lines of a Markdown table: ``header``, a left-aligned delimiter, one line per row."""
    return [_row(header), _delimiter(["---"] * len(header)), *(_row(r) for r in rows)]


def _row(cells: Sequence[str]) -> str:
    """One Markdown table row."""
    return "| " + " | ".join(cells) + " |"


def _delimiter(cells: Sequence[str]) -> str:
    """A Markdown delimiter row (``---`` left, ``---:`` right-aligned columns)."""
    return "|" + "|".join(cells) + "|"


def _f(v: Any) -> str:
    return f"{v:.4f}" if isinstance(v, float | int | np.floating) and v != "" else ""


def _i(v: Interval | None) -> str:
    return str(v) if v is not None else "-"


def build_table(
    title: str,
    drl_returns: Mapping[str, Array],
    reference_returns: Mapping[str, Array],
    paper: Mapping[str, Sequence[float]],
    pairs: Sequence[tuple[str, str, str, str]] = (),
    gap_reference: str | None = None,
    notes: Sequence[str] = (),
) -> PerformanceTable:
    """Assemble a :class:`PerformanceTable`.

    Parameters
    ----------
    drl_returns : SSDP -> ``(runs, episodes)`` per-episode returns on the common test set.
    reference_returns : reference name -> ``(episodes,)`` on the same test set.
    pairs : ``(a, b, ref_a, ref_b)``: compare SSDP ``a - b`` and reference ``ref_a - ref_b``.
    """
    drl = {k: np.asarray(v, dtype=np.float64).mean(axis=1) for k, v in drl_returns.items()}
    refs = {k: float(np.mean(v)) for k, v in reference_returns.items()}
    comps = []
    for a, b, ra, rb in pairs:
        if a not in drl_returns or b not in drl_returns:
            continue
        ea, eb = np.asarray(drl_returns[a]), np.asarray(drl_returns[b])
        runs = min(ea.shape[0], eb.shape[0])
        across_runs = mean_interval(drl[a][:runs] - drl[b][:runs]) if runs > 1 else None
        across_eps = paired_difference(ea.mean(axis=0), eb.mean(axis=0))
        ref = (
            paired_difference(reference_returns[ra], reference_returns[rb])
            if ra in reference_returns and rb in reference_returns
            else None
        )
        comps.append(Comparison(f"{a} - {b}", across_runs, across_eps, ref, f"{ra} - {rb}"))
    return PerformanceTable(title, drl, refs, paper, comps, gap_reference, list(notes))
