"""Atomic file writes (write to a temporary file in the same folder, then rename).

Files come out with the permissions a plain ``open()`` gives them
(``0o666 & ~umask``), so results can be shared; ``tempfile.mkstemp`` would make
every one ``0o600``. A writer's bytes are produced in memory first and then written
with plain ``write`` calls, so a full disk is an ``OSError`` (``ENOSPC``) whatever
the writer (``torch.save`` on a file handle reports it as a ``RuntimeError`` of its
zip writer); it, a read-only or missing folder, become an :class:`OutputError`
naming the path. A failed write leaves the old file as it was.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import secrets
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

__all__ = [
    "OutputError",
    "output_error",
    "load_torch",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "write_csv",
    "row_columns",
    "read_json",
    "read_rows",
]


class OutputError(ValueError):
    """A result file or folder cannot be written: read-only, missing, not a folder, or the
    disk is full. A ``ValueError``, so the CLI prints it as one line (exit status 2)."""


_FULL = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}
_READ_ONLY = {errno.EROFS, errno.EACCES, errno.EPERM}


def output_error(path: str | os.PathLike[str], exc: OSError) -> OutputError:
    """The :class:`OutputError` for ``exc`` raised while writing ``path``."""
    reason = exc.strerror or type(exc).__name__
    if exc.errno in _FULL:
        return OutputError(
            f"{path}: disk full ({reason}); free some space and rerun the same command to resume"
        )
    if exc.errno in _READ_ONLY:
        return OutputError(f"{path}: cannot write there ({reason}); choose a writable --out folder")
    return OutputError(f"{path}: cannot write ({reason})")


def atomic_write(path: str | os.PathLike[str], writer: Callable[[IO[bytes]], Any]) -> Path:
    """Call ``writer(file)`` on an in-memory buffer, write that to a temporary file, fsync
    it, then rename it onto ``path``.

    A reader never sees a half-written file; an interrupted or failed write leaves the
    old one (and no temporary file). ``OSError`` becomes :class:`OutputError`.
    """
    target = Path(path)
    buf = io.BytesIO()
    writer(buf)
    data = buf.getbuffer()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = _create_temporary(target)
    except OSError as exc:
        raise output_error(target, exc) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise output_error(target, exc) from None
        raise
    finally:
        data.release()
    return target


def load_torch(path: str | os.PathLike[str], what: str, advice: str) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU; a file torch cannot read (random
    bytes, truncated, pickled objects beyond tensors) is a one-line ``ValueError`` naming
    ``what`` and ``path`` with ``advice`` (e.g. "delete it to retrain that step").

    torch's own message is left out on purpose: it suggests ``weights_only=False``, which
    would execute code from the file.
    """
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{what} {path}: missing; {advice}") from None
    except OSError as exc:
        raise ValueError(f"{what} {path}: cannot read ({exc.strerror}); {advice}") from None
    except Exception:  # noqa: BLE001 - torch raises many types on corrupt files
        raise ValueError(
            f"{what} {path}: unreadable or corrupt (not a file this package wrote, or "
            f"truncated); {advice}"
        ) from None


def _create_temporary(target: Path) -> tuple[int, Path]:
    """Create a new, empty temporary file beside ``target``; return its descriptor and path.

    ``O_CREAT | O_EXCL`` with mode ``0o666``: the kernel applies the umask at
    creation, as for ``open()``, with no process-wide umask read (which would race
    with other threads).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = target.parent / f".{target.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{target}: no free temporary file name beside it")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Atomically write ``data``."""
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Atomically write ``text`` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Atomically write ``data`` as indented, key-sorted JSON."""
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read JSON, turning a corrupt file into a ``ValueError`` that names it."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: corrupt JSON ({exc}); delete it to start over") from exc


def write_csv(
    path: str | os.PathLike[str], rows: Iterable[Mapping[str, Any]], columns: Sequence[str]
) -> Path:
    """Atomically write ``rows`` (dicts) as CSV with a header of ``columns``."""
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow(row)
    return atomic_write_text(path, buf.getvalue())


def row_columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """Every key of ``rows``, in the order first met: the header of rows that differ."""
    return list(dict.fromkeys(k for r in rows for k in r))


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a CSV file as dicts; ``ValueError`` naming the file when it is missing."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: missing (run the experiment first)")
    with p.open(newline="") as fh:
        return list(csv.DictReader(fh))
