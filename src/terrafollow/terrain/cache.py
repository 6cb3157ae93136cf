"""A least-recently-used cache of raster blocks bounded in bytes, shared by the tiles of a Terrain."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np


class BlockCache:
    """Keeps float32 blocks up to ``max_bytes`` in total; the most recent block is always kept."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = int(max_bytes)
        self.nbytes = 0
        self.misses = 0
        self._blocks: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()

    def get(self, key: tuple[int, int]) -> np.ndarray | None:
        block = self._blocks.get(key)
        if block is not None:
            self._blocks.move_to_end(key)
        return block

    def put(self, key: tuple[int, int], block: np.ndarray) -> None:
        old = self._blocks.pop(key, None)
        if old is not None:
            self.nbytes -= old.nbytes
        self._blocks[key] = block
        self.nbytes += block.nbytes
        self.misses += 1
        while self.nbytes > self.max_bytes and len(self._blocks) > 1:
            _, dropped = self._blocks.popitem(last=False)
            self.nbytes -= dropped.nbytes

    def clear(self) -> None:
        self._blocks.clear()
        self.nbytes = 0
