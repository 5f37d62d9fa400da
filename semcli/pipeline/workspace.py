"""Reusable scratch arrays of a mapping run, so the per-frame stages allocate nothing once the first frame is done.

The cloud, height and fusion stages take an optional :class:`Workspace`; their outputs are then views into its
arrays, valid until the next frame is processed with the same workspace. The arrays grow to the largest frame
(points) and map (cells) asked for and are then reused: memory depends on the frame size and the mapped area,
not on the number of frames.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import DTypeLike


class Workspace:
    """Named, grow-only scratch arrays shared by the map stages of one run."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...], dtype: DTypeLike, fill: float | None = None) -> np.ndarray:
        """A C-contiguous ``shape`` view of the buffer ``name``, (re)allocated when too small or of another dtype.

        ``fill`` initialises a newly allocated buffer (kernels that need an invariant state, such as fusion's
        all −1 cell slots, restore it before they return); a reused buffer keeps its content.
        """
        size = math.prod(shape)
        buf = self._buffers.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = np.empty(size, dtype) if fill is None else np.full(size, fill, dtype)
            self._buffers[name] = buf
        return buf[:size].reshape(shape)

    def records(self, name: str, rows: int, row_shape: tuple[int, ...], dtype: DTypeLike) -> np.ndarray:
        """The first ``rows`` rows of the buffer ``name`` of ``row_shape`` rows, kept across growth (its capacity
        doubles, the rows held are copied): for records that accumulate over a run's frames."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape[1:] != row_shape or buf.dtype != dtype:
            buf = np.empty((max(rows, 1), *row_shape), dtype)
        elif buf.shape[0] < rows:
            buf = np.concatenate([buf, np.empty((max(rows, 2 * buf.shape[0]) - buf.shape[0], *row_shape), dtype)])
        self._buffers[name] = buf
        return buf[:rows]

    @property
    def nbytes(self) -> int:
        """Total size of the buffers held."""
        return sum(b.nbytes for b in self._buffers.values())
