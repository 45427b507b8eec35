"""``v2xplatoon report DIR``: one Markdown report and one self-contained HTML page.

Collects every Markdown table (``*.md``), figure (``*.png``) and run
configuration (``config.json`` / ``job.json``) found under ``DIR`` - the
tables already carry the paper's numbers beside ours - plus the versions of
the software used. The HTML page embeds the figures, so it can be mailed.
"""

from __future__ import annotations

import base64
import html
import json
import platform
import re
from pathlib import Path
from typing import Any

from v2xplatoon.io import atomic_write_text
from v2xplatoon.runs.folder import CONFIG, EVAL_SUMMARY, JOB_MARKER
from v2xplatoon.runs.progress import bar

__all__ = ["build_report", "versions", "markdown_to_html"]

REPORT_NAMES = ("report.md", "report.html")


def versions() -> dict[str, str]:
    """Versions of Python, the platform and the packages a result depends on."""
    from v2xplatoon.provenance import versions as installed

    found = installed(("v2xplatoon", "numpy", "scipy", "torch", "gymnasium", "matplotlib", "ray"))
    python = found.pop("python") or ""
    packages = {k: v or "not installed" for k, v in found.items()}
    return {"python": python, "platform": platform.platform(), **packages}


def _configs(paths: list[Path], tick: Any) -> list[tuple[Path, str]]:
    found = []
    for path in paths:
        tick()
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
        if path.name == JOB_MARKER:
            data = {"fn": data.get("fn"), "spec": data.get("spec")}
        found.append((path, json.dumps(data, indent=1, sort_keys=True)))
    return found


def _safety_section(root: Path, paths: list[Path], tick: Any) -> list[str]:
    """Minimum gap, collisions and spacing-error amplification of every evaluated member."""
    rows = []
    for path in paths:
        tick()
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
        for name, s in data.items():
            if isinstance(s, dict) and "min_gap" in s:
                amp = ", ".join(f"{a:.3f}" for a in s.get("spacing_amplification", []))
                rows.append(
                    f"| {path.parent.relative_to(root)} | {name} | {s['min_gap']:.2f} | "
                    f"{s.get('collisions', 0)} | {amp or '-'} |"
                )
    if not rows:
        return []
    return [
        "## Safety and string stability",
        "",
        "Minimum bumper-to-bumper gap over the test episodes, episodes with a collision "
        "(gap <= 0), and the mean ratio ||e_p,i|| / ||e_p,i-1|| along the platoon "
        "(i = 2..N-1; below 1: spacing errors shrink).",
        "",
        "| run | member | min gap [m] | collisions | amplification |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def build_report(root: str | Path, quiet: bool = True) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``root``; returns their paths.

    Unless ``quiet``, a bar on stderr counts the files read (tables, figures, run
    configurations and evaluation summaries). Raises ``ValueError`` when
    ``root`` is not a folder or holds no results.
    """
    base = Path(root)
    if not base.is_dir():
        raise ValueError(f"report: {base} is not a folder")
    tables = [p for p in sorted(base.rglob("*.md")) if p.name not in REPORT_NAMES]
    figures = sorted(base.rglob("*.png"))
    if not (tables or figures):
        raise ValueError(f"report: no tables (*.md) or figures (*.png) under {base}")
    jsons = sorted(base.rglob("*.json"))
    config_paths = [p for p in jsons if p.name in (CONFIG, JOB_MARKER)]
    summaries = [p for p in jsons if p.name == EVAL_SUMMARY]
    files = len(tables) + len(figures) + len(config_paths) + len(summaries)
    with bar(files, f"report {base.name}", "file", quiet) as progress:
        tick = progress.update
        configs = _configs(config_paths, tick)
        md, page = _build(base, tables, figures, configs, summaries, tick)
    md_path = atomic_write_text(base / "report.md", md)
    html_path = atomic_write_text(base / "report.html", page)
    return md_path, html_path


def _build(
    base: Path,
    tables: list[Path],
    figures: list[Path],
    configs: list[tuple[Path, str]],
    summaries: list[Path],
    tick: Any,
) -> tuple[str, str]:
    """The report's Markdown and HTML texts."""
    md = [f"# v2xplatoon report: {base.name}", ""]
    md += ["Tables carry the paper's figures beside ours; see each table's notes.", ""]
    for path in tables:
        tick()
        md += [f"## {path.relative_to(base)}", "", path.read_text().strip(), ""]
    for path in figures:
        rel = path.relative_to(base)
        md += [f"## {rel}", "", f"![{path.stem}]({rel})", ""]
    md += _safety_section(base, summaries, tick)
    md += ["## Versions", "", "| package | version |", "|---|---|"]
    md += [f"| {k} | {v} |" for k, v in versions().items()]
    md += ["", "## Run configurations", ""]
    for path, text in configs:
        md += [
            f"<details><summary>{path.relative_to(base)}</summary>",
            "",
            "```json",
            text,
            "```",
            "",
            "</details>",
            "",
        ]
    return "\n".join(md) + "\n", markdown_to_html("\n".join(md), base, tick)


def markdown_to_html(text: str, base: Path, tick: Any = None) -> str:
    """Convert the Markdown subset the report uses (headings, tables, images, code, details)."""
    out = [
        "<!doctype html><html><head><meta charset='utf-8'><title>v2xplatoon report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px}"
        "img{max-width:100%}pre{background:#f4f4f4;padding:6px}</style></head><body>",
    ]
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            out.append("<pre>" + html.escape("\n".join(lines[i + 1 : j])) + "</pre>")
            i = j + 1
            continue
        if line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            out.append(_table(rows))
            continue
        m = re.match(r"^(#+) (.*)", line)
        img = re.match(r"^!\[(.*)\]\((.*)\)$", line)
        if m:
            level = len(m.group(1))
            out.append(f"<h{level}>{html.escape(m.group(2))}</h{level}>")
        elif img:
            if tick is not None:
                tick()
            data = base64.b64encode((base / img.group(2)).read_bytes()).decode()
            out.append(
                f"<img alt='{html.escape(img.group(1))}' src='data:image/png;base64,{data}'>"
            )
        elif line.startswith("<"):
            out.append(line)  # our own <details> markup
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
        i += 1
    out.append("</body></html>")
    return "\n".join(out)


def _table(rows: list[str]) -> str:
    cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
    body = [c for c in cells if not all(re.fullmatch(r":?-+:?", x) for x in c if x)]
    head, rest = body[0], body[1:]
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rest)
    return f"<table><tr>{h}</tr>{b}</table>"
