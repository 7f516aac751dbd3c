"""The default intra-op thread count: free cores, one left for the prefetch thread, the user's choice first."""

from __future__ import annotations

import pytest

from bootstap.runtime.threads import available_cores, choose


@pytest.mark.parametrize("cores,load,prefetch,torch_threads,opencv", [
    (2, 0.0, 0, 2, None),  # idle 2-core machine, data inline: both cores
    (2, 0.0, 2, 1, 1),  # a prefetch thread gets a core of its own
    (2, 1.3, 0, 1, 1),  # another job on one core: one thread, no barrier waits on a descheduled thread
    (2, 5.6, 2, 1, 1),  # busier than the machine: still one
    (16, 3.0, 2, 12, 1),
    (1, 0.0, 2, 1, 1),
])
def test_default_counts_the_free_cores(cores, load, prefetch, torch_threads, opencv):
    c = choose(0, prefetch, cores=cores, load=load, env={})
    assert (c.torch_threads, c.opencv_threads) == (torch_threads, opencv)
    assert f"{cores} core" in c.describe() and f"threads: torch {torch_threads} intra-op" in c.describe()


def test_the_users_choice_wins():
    assert choose(3, 2, cores=2, load=5.0, env={}).torch_threads == 3
    assert choose(0, 0, cores=2, load=0.0, env={"OMP_NUM_THREADS": "1"}).reason == "OMP_NUM_THREADS"
    assert choose(0, 0, cores=8, load=0.0, env={"LOCAL_WORLD_SIZE": "4"}).torch_threads == 2  # ranks share a node


def test_available_cores_is_the_affinity_mask():
    import os

    assert 1 <= available_cores() <= len(os.sched_getaffinity(0))
