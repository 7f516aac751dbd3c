"""Runtime plumbing: process groups, model sharding, metric logging."""
