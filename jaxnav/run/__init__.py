"""What the drivers share: checkpoints, metrics files, the chunked training loop."""
