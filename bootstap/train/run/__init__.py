"""The training run around the step: building the state, the loop, checkpoints, evaluation and the audit."""
