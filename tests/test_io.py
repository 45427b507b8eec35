"""Result files: atomic writes that come out with the permissions the umask gives."""

import errno
import os
import stat

import pytest

from v2xplatoon.io import (
    atomic_write,
    atomic_write_json,
    atomic_write_text,
    load_torch,
    output_error,
    read_rows,
    write_csv,
)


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


def test_torch_files_written_through_a_buffer_have_the_bytes_of_a_direct_save(tmp_path):
    import torch

    state = {"w": torch.arange(6.0).reshape(2, 3), "b": torch.ones(3)}
    atomic_write(tmp_path / "a.pt", lambda fh: torch.save(state, fh))
    with open(tmp_path / "b.pt", "wb") as fh:
        torch.save(state, fh)
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    assert torch.equal(load_torch(tmp_path / "a.pt", "checkpoint", "x")["w"], state["w"])


def test_unreadable_torch_files_name_the_path_and_never_suggest_weights_only(tmp_path):
    bad = tmp_path / "step_003.pt"
    bad.write_bytes(os.urandom(512))
    for path, needle in ((bad, "unreadable or corrupt"), (tmp_path / "absent.pt", "missing")):
        with pytest.raises(ValueError) as err:
            load_torch(path, "checkpoint", "delete it to retrain that step")
        text = str(err.value)
        assert text.startswith(f"checkpoint {path}: {needle}") and "delete it" in text
        assert "weights_only" not in text and "\n" not in text


@pytest.mark.parametrize(
    "code,needle",
    [
        (errno.ENOSPC, "disk full"),
        (errno.EROFS, "choose a writable --out folder"),
        (errno.EACCES, "choose a writable --out folder"),
        (errno.ENOENT, "cannot write"),
    ],
)
def test_output_errors_name_the_path(tmp_path, code, needle):
    err = output_error(tmp_path / "x.csv", OSError(code, os.strerror(code)))
    assert isinstance(err, ValueError) and str(err).startswith(f"{tmp_path / 'x.csv'}: ")
    assert needle in str(err) and os.strerror(code) in str(err)


def test_a_writer_that_fails_creates_no_file(tmp_path):
    def fail(fh):
        fh.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "new.pt", fail)
    assert list(tmp_path.iterdir()) == []
