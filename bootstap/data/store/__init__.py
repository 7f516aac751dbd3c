"""Tar shards of fixed-length clips: the shard source, its manifest, and shard order under refresh."""
