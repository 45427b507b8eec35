"""Replay buffer of an ensemble: one ring of transitions per member (docs/fhddpg.md §6).

Each field (``obs``, ``action``, ...) is one ``(R, capacity, width)`` tensor on the
training device. Minibatches are indexed by uniforms the caller drew in its fixed
order of draws: row ``floor(u * filled)`` of the ``filled = min(stored, capacity)``
rows stored so far, i.e. uniform with replacement, the newest transition included.
"""

from __future__ import annotations

from collections.abc import Mapping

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
        self.data = {
            name: torch.zeros((members, capacity, w), device=device) for name, w in widths.items()
        }
        self.stored = 0
        """Transitions added so far (including overwritten ones)."""
        self._rows = torch.arange(members, device=device).view(-1, 1)

    def add(self, **fields: Tensor | Array) -> None:
        """Append one transition per member; ``fields[name]`` is ``(R, width)``."""
        pos = self.stored % self.capacity
        for name, store in self.data.items():
            store[:, pos] = torch.as_tensor(fields[name], dtype=torch.float32, device=store.device)
        self.stored += 1

    def sample(self, uniforms: Array) -> dict[str, Tensor]:
        """Minibatch ``name -> (R, B, width)`` at rows ``floor(uniforms (R, B) * filled)``."""
        filled = min(self.stored, self.capacity)
        idx = torch.as_tensor(
            np.floor(uniforms * filled).astype(np.int64), device=self._rows.device
        )
        return {name: store[self._rows, idx] for name, store in self.data.items()}
