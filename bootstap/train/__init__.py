"""BootsTAP training: the step, its losses and pseudo-labels, the loop, batches and checkpoints."""
