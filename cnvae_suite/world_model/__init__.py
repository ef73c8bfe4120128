"""Stage 4, world model: the (C)NVAE, its config, training loop, post-training fit and checkpoints."""
