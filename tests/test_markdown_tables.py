"""The Markdown table checker itself: it accepts good tables and flags each kind of bad one."""

from markdown_tables import cells, table_problems

GOOD = """### Table

| SSDP | Average | note |
|---|---:|:-:|
| P1 | -1.9 | a \\| b |
| P2 | -1.8 | |

Text after a blank line.
"""


def test_well_formed_tables_pass_and_escaped_pipes_stay_in_their_cell():
    assert table_problems(GOOD) == []
    assert cells("| P1 | -1.9 | a \\| b |") == [" P1 ", " -1.9 ", " a \\| b "]
    assert table_problems("| a | b |\n|---|---|\n") == []  # table at the start and end of a file
    code = "```\n| not | a table\n```\n"
    assert table_problems(code) == []


def test_the_old_table3_delimiter_is_flagged():
    header = "| " + " | ".join(f"c{i}" for i in range(12)) + " |"
    old = header + "\n|---|" + "---:|" * 12 + "\n| " + " | ".join("1" * 12) + " |\n"
    assert table_problems(old) == ["line 2: delimiter row has 13 cells, header 12"]


def test_each_kind_of_malformed_table_is_flagged():
    assert table_problems("| a | b |\n|---|---|\n| 1 | 2 | 3 |\n") == [
        "line 3: row has 3 cells, header 2"
    ]
    assert table_problems("| a | b |\n| 1 | 2 |\n") == [
        "line 1: table header without a delimiter row below it"
    ]
    assert table_problems("| a |\n|---|\n| 1 |\nmore text\n") == [
        "line 4: text right after the table (renders as a row)"
    ]
    before = table_problems("Some text:\n| a |\n|---|\n")
    assert before == ["line 2: no blank line before the table"]
