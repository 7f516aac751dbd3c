"""Getting data in: `bootstap ingest` (one input to shards, the manifest), live ingestion (`--watch`) and `bootstap inspect`."""
