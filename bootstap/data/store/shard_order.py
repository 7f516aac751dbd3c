"""Which shards a reader reads in an epoch, and how shards found by a refresh join (`ShardClipSource`).

Shard ids are indices into the list in force, which only grows, by appending (a manifest's shards
come in (added, name) order, `manifest.shard_list`), so a shard's id never changes and every reader
(DDP rank x DataLoader worker, `partition.py`) that knows a shard gives it the same id.

* An epoch starts with the ``n0`` shards in force then. With ``n0 >= R`` readers (by unit), reader
  ``r`` owns the ids ``i`` with ``i % R == r`` and reads them in an order shuffled by
  (seed, epoch, r); otherwise (by item) every reader walks all ``n0`` in one shared order and keeps
  every R-th sample.
* ``data.refresh_every=N`` re-reads the inputs at steps that are multiples of N (a pure function of
  the step). Shards that are new are appended to the list in force. In a by-unit epoch, the new
  shards this reader owns (by the same ``i % R`` rule, so readers stay disjoint) are appended to the
  end of the current epoch's order, shuffled by (seed, epoch, r, k) for the epoch's k-th refresh:
  they are read after the shards the epoch already had, without waiting for the next epoch. If the
  reader has already read its whole order, or the epoch is by item (all readers must walk the same
  shards), they join at the next epoch instead, which starts with every shard in force.
* The source's state holds the shard list in force, the manifest versions, the epoch's ``n0`` and
  its refreshes as (emitted position, shard count) pairs; a restore replays the epoch with the
  refreshes applied at the same positions, so resuming gives the uninterrupted run's clips.
  Refreshes after the restore read the manifest as it is then.
* Readers read the manifest at slightly different wall times, so one may adopt a version one
  refresh later than another; ids still agree, so by-unit readers stay disjoint. Only the one
  epoch in which a reader's list first reaches R shards (by item -> by unit) can overlap with a
  reader that is still by item.
* Shards that leave a manifest (an input ingested again) stay in the list; a missing file is
  skipped and counted like any unreadable shard.
"""

from __future__ import annotations

import numpy as np

from bootstap.data.core.partition import Reader


def epoch_order(seed: int, epoch: int, reader: Reader, n0: int) -> list[int]:
    """The shard ids `reader` walks in `epoch` when it starts with `n0` shards."""
    if reader.by_unit(n0):
        mine = reader.units(n0)
        return [mine[j] for j in np.random.default_rng([seed, epoch, reader.index, 1]).permutation(len(mine))]
    return [int(j) for j in np.random.default_rng([seed, epoch, 2]).permutation(n0)]


def joined_order(seed: int, epoch: int, reader: Reader, k: int, lo: int, hi: int) -> list[int]:
    """The ids in [lo, hi) that `reader` owns (by unit), in the order they join the epoch at its k-th refresh."""
    mine = [i for i in range(lo, hi) if i % reader.count == reader.index]
    return [mine[j] for j in np.random.default_rng([seed, epoch, reader.index, 4, k]).permutation(len(mine))]
