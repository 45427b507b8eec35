"""Replay buffer of an ensemble: one ring of transitions per member (docs/fhddpg.md §6).

The fields (``obs``, ``action``, ...) are column ranges of one ``(R, capacity, W)``
tensor on the training device (``W`` the sum of their widths), so a transition is
written and a minibatch gathered in one indexing operation each. Minibatches are
indexed by uniforms the caller drew in its fixed order of draws: row
``floor(u * filled)`` of the ``filled = min(stored, capacity)`` rows stored so far,
i.e. uniform with replacement, the newest transition included.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

__all__ = ["ReplayBuffer"]

Array = NDArray[np.float64]


class ReplayBuffer:
    """``R`` ring buffers of ``capacity`` transitions with the fields ``widths``.

    Parameters
    ----------
    members : ensemble size R.
    capacity : transitions kept per member; when full the oldest is overwritten.
    widths : field name -> width, e.g. ``{"obs": D, "action": 1, "target": 1}``.
    device : torch device of the storage.
    """

    def __init__(
        self,
        members: int,
        capacity: int,
        widths: Mapping[str, int],
        device: torch.device | str = "cpu",
    ) -> None:
        self.capacity = capacity
        self.columns: dict[str, slice] = {}
        """Field name -> its columns of :attr:`storage`."""
        start = 0
        for name, w in widths.items():
            self.columns[name] = slice(start, start + w)
            start += w
        self.storage = torch.zeros((members, capacity, start), device=device)
        """Every field, ``(R, capacity, W)``."""
        self.stored = 0
        """Transitions added so far (including overwritten ones)."""
        self._offsets = torch.arange(members, device=device).view(-1, 1) * capacity
        """``(R, 1)`` each member's first row in the flat ``(R * capacity, W)`` storage."""

    def add(self, **fields: Tensor | Array) -> None:
        """Append one transition per member; ``fields[name]`` is ``(R, width)``."""
        self.add_rows(None, **fields)

    def add_rows(self, members: Sequence[int] | None, **fields: Tensor | Array) -> None:
        """Append one transition for each of ``members`` (ascending; ``None``: all), whose
        ``fields[name]`` is ``(len(members), width)``; the other members' rings stay as they
        are (members that stopped training, docs/fhddpg.md §16)."""
        pos = self.stored % self.capacity
        row = self.storage[:, pos]
        for name, cols in self.columns.items():
            value = torch.as_tensor(fields[name], dtype=torch.float32, device=row.device)
            if members is None:
                row[:, cols] = value
            else:
                row[list(members), cols] = value
        self.stored += 1

    def add_row(self, row: Array) -> None:
        """Append one transition per member given as its whole row ``(R, W)``: the fields'
        columns side by side in :attr:`columns`' order (one copy instead of one per field,
        the same float32 values)."""
        self.storage[:, self.stored % self.capacity] = torch.as_tensor(
            row, dtype=torch.float32, device=self.storage.device
        )
        self.stored += 1

    def sample(self, uniforms: Array) -> dict[str, Tensor]:
        """Minibatch ``name -> (R, B, width)`` at rows ``floor(uniforms (R, B) * filled)``."""
        return self.sample_rows(uniforms, None)

    def sample_rows(self, uniforms: Array, members: Sequence[int] | None) -> dict[str, Tensor]:
        """:meth:`sample` from the rings of ``members`` only (``None``: all), ``uniforms``
        ``(len(members), B)``."""
        filled = min(self.stored, self.capacity)
        idx = torch.as_tensor(
            np.floor(uniforms * filled).astype(np.int64), device=self._offsets.device
        )
        offsets = self._offsets if members is None else self._offsets[list(members)]
        return self.gather(offsets + idx)

    def flat_rows(self, uniforms: Array, stored: NDArray[np.int64]) -> Tensor:
        """The rows :meth:`sample` would gather, for several draws at once: ``uniforms
        (R, n, B)`` drawn for the times the buffer holds ``stored (n,)`` transitions.
        Returns ``(n, R, B)`` indices into the flat ``(R * capacity, W)`` storage, for
        :meth:`gather`."""
        filled = np.minimum(stored, self.capacity)
        idx = np.floor(uniforms * filled[None, :, None]).astype(np.int64)
        rows = torch.as_tensor(idx, device=self._offsets.device) + self._offsets.unsqueeze(1)
        return rows.transpose(0, 1)

    def gather(self, rows: Tensor) -> dict[str, Tensor]:
        """Minibatch ``name -> (R, B, width)`` at flat storage rows ``rows (R, B)``."""
        batch = self.storage.view(-1, self.storage.shape[-1]).index_select(0, rows.reshape(-1))
        batch = batch.view(*rows.shape, -1)
        return {name: batch[..., cols] for name, cols in self.columns.items()}
