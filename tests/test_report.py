"""The report collects tables, figures, configurations and versions."""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from v2xplatoon.cli import main  # noqa: E402


def test_report_collects_everything(tmp_path, capsys):
    (tmp_path / "sub").mkdir()
    (tmp_path / "table3.md").write_text(
        "| SSDP | Average | Paper |\n|---|---|---|\n| P1 | -1.9 | -1.9 |\n"
    )
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    fig.savefig(tmp_path / "sub" / "fig.png")
    (tmp_path / "sub" / "config.json").write_text(json.dumps({"seed": 3}))
    assert main(["report", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text()
    page = (tmp_path / "report.html").read_text()
    assert "table3.md" in md and "sub/fig.png" in md and '"seed": 3' in md and "numpy" in md
    assert "<td>-1.9</td>" in page and "data:image/png;base64," in page
    assert main(["report", str(tmp_path)]) == 0  # rerun does not include its own output twice
    assert (tmp_path / "report.md").read_text().count("## table3.md") == 1


def test_report_on_empty_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no tables" in capsys.readouterr().err
