"""The stream plumbing every source stands on: clip and record types, input specs, sampling, partitions over ranks and workers, query sampling, stream mixing, object-storage URLs."""
