"""A progress bar over training steps of many runs, fed by their ``progress.json`` files.

Jobs may run in other processes or on other Ray nodes sharing the folder, so
the bar polls the files the runs write after every finished step.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from v2xplatoon.runs.folder import RunFolder

__all__ = ["StepProgress"]


class StepProgress:
    """Context manager showing ``steps done / total`` over the run folders ``dirs``;
    ``steps[i]`` is the number of steps run ``i`` trains (all passes)."""

    def __init__(
        self,
        dirs: Sequence[str | Path],
        steps: Sequence[int],
        runs: int,
        desc: str,
        quiet: bool = False,
        interval: float = 1.0,
    ) -> None:
        if len(steps) != len(dirs):
            raise ValueError(f"steps: one count per run folder, got {len(steps)} for {len(dirs)}")
        self.folders = [RunFolder(d) for d in dirs]
        self.total = int(sum(steps))
        self.runs = runs
        self.desc = desc
        self.quiet = quiet
        self.interval = interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bar = None

    def _done(self) -> int:
        return sum(f.steps_done() for f in self.folders)

    def _poll(self) -> None:
        while not self._stop.wait(self.interval):
            self.refresh()

    def refresh(self) -> None:
        """Update the bar from the files now."""
        if self._bar is not None:
            done = min(self._done(), self.total)
            self._bar.n = done
            self._bar.refresh()

    def __enter__(self) -> StepProgress:
        if not self.quiet:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=self.total,
                desc=f"{self.desc} ({self.runs} runs)",
                unit="step",
                dynamic_ncols=True,
            )
            self.refresh()
            self._thread = threading.Thread(target=self._poll, daemon=True)
            self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self.refresh()
            self._bar.close()
