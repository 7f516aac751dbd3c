"""The data side of training: sources -> per-step batches (real clips with their views, synthetic clips), in
this process or in worker processes, resumable."""
