"""Progress bars on stderr: training steps of many runs, and long roll-outs.

:class:`StepProgress` counts training steps from the runs' ``progress.json``
files: jobs may run in other processes or on other Ray nodes sharing the
folder, so the bar polls the files the runs write after every finished step.
:func:`rollout_progress` shows one bar per roll-out of at least
:data:`LONG_ROLLOUT` steps (a drive cycle, a huge horizon). Bars write only to
stderr and never touch a result.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any

from v2xplatoon.runs.folder import RunFolder
from v2xplatoon.sim.rollout import count_steps

__all__ = ["StepProgress", "rollout_progress", "LONG_ROLLOUT", "bar"]

LONG_ROLLOUT = 1000
"""Roll-outs of at least this many steps get a bar (the paper's K = 100 episodes do not;
WLTC class 3b at dt = 0.1 s has 18,000)."""


def bar(total: int, desc: str, unit: str, quiet: bool = False) -> Any:
    """A ``tqdm`` bar on stderr over ``total`` ``unit`` s (disabled when ``quiet``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, disable=quiet)


@contextmanager
def rollout_progress(
    desc: str = "roll-out", quiet: bool = False, min_steps: int = LONG_ROLLOUT
) -> Iterator[None]:
    """Within the block, each roll-out of at least ``min_steps`` steps shows a step bar."""
    if quiet:
        yield
        return
    with count_steps(lambda steps: bar(steps, desc, "step") if steps >= min_steps else None):
        yield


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
            self._bar = bar(self.total, f"{self.desc} ({self.runs} runs)", "step")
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
