"""Which reader gets which item: the split rule shared by the MCAP and tar-shard sources.

A *reader* is one (DDP rank, DataLoader worker) pair. With ``R = world_size * num_workers``
readers, reader ``r = rank * num_workers + worker``:

* **by unit** (enough units, ``n_units >= R``): unit ``i`` (a stream, a shard; sorted globally)
  belongs to reader ``i % R``. Readers never open each other's units.
* **by item** (fewer units than readers): every reader walks all units in the same
  epoch-seeded order and keeps the items whose running position ``p`` has ``p % R == r``.

Either way, in one epoch no item is read by two readers and together they read all of them.
When a source is built with the default ``worker=0, num_workers=1`` and iterated inside a
PyTorch DataLoader worker, the worker id and count are taken from ``get_worker_info()``.
"""

from __future__ import annotations

import dataclasses
import sys

from bootstap.data.core.types import SkipLog


@dataclasses.dataclass(frozen=True)
class Reader:
    index: int  # r
    count: int  # R

    def by_unit(self, n_units: int) -> bool:
        return n_units >= self.count

    def units(self, n_units: int) -> list[int]:
        """Unit indices this reader owns in by-unit mode (all of them in by-item mode)."""
        if not self.by_unit(n_units):
            return list(range(n_units))
        return list(range(self.index, n_units, self.count))

    def owns_position(self, position: int, n_units: int) -> bool:
        """In by-item mode, whether the item at running `position` is this reader's."""
        return self.by_unit(n_units) or position % self.count == self.index


def reader_for(rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1) -> Reader:
    """The reader slot, filling in the DataLoader worker when none was given explicitly."""
    if num_workers == 1 and worker == 0 and "torch" in sys.modules:
        from torch.utils.data import get_worker_info

        info = get_worker_info()
        if info is not None:
            worker, num_workers = info.id, info.num_workers
    if not (0 <= rank < world_size and 0 <= worker < num_workers):
        raise ValueError(f"bad reader slot rank={rank}/{world_size} worker={worker}/{num_workers}")
    return Reader(rank * num_workers + worker, world_size * num_workers)


class SlotSource:
    """What every clip source shares: its reader slot, skip log and epoch / position counters.

    The slot (rank, world_size, worker, num_workers) is validated at construction and resolved
    lazily, so a copy handed to a DataLoader worker resolves that worker's slot (`reader_for`).
    Subclasses call ``super().__init__(name, rank, world_size, worker, num_workers)`` first.
    """

    def __init__(self, name: str, rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1) -> None:
        reader_for(rank, world_size, worker, num_workers)  # validate the slot now
        self._slot = (rank, world_size, worker, num_workers)
        self._reader: Reader | None = None
        self.skips = SkipLog(name)
        self.epoch, self.pos = 0, 0

    @property
    def reader(self) -> Reader:
        if self._reader is None:
            self._reader = reader_for(*self._slot)
        return self._reader

    def refresh_reader(self) -> bool:
        """Resolve the slot again (a DataLoader worker's copy gets its own); True when it changed."""
        reader = reader_for(*self._slot)
        changed = reader != self._reader
        self._reader = reader
        return changed
