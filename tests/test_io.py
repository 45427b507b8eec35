"""Result files: atomic writes that come out with the permissions the umask gives."""

import os
import stat

import pytest

from v2xplatoon.io import atomic_write, atomic_write_json, atomic_write_text, read_rows, write_csv


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_result_files_get_the_mode_a_plain_open_gives(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        paths = [
            write_csv(tmp_path / "t.csv", [{"a": 1}], ["a"]),
            atomic_write_json(tmp_path / "t.json", {"a": 1}),
            atomic_write_text(tmp_path / "t.md", "| a |\n|---|\n"),
        ]
        with open(tmp_path / "plain.txt", "w") as fh:
            fh.write("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode) == mode
    for path in paths:
        assert stat.S_IMODE(path.stat().st_mode) == mode, path.name


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path):
    write_csv(tmp_path / "t.csv", [{"a": 1}], ["a"])
    write_csv(tmp_path / "t.csv", [{"a": 2}, {"a": 3}], ["a"])
    assert read_rows(tmp_path / "t.csv") == [{"a": "2"}, {"a": "3"}]

    def fail(fh):
        fh.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "t.csv", fail)
    assert read_rows(tmp_path / "t.csv") == [{"a": "2"}, {"a": "3"}]  # the old file is kept
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]
