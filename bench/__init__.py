"""`make bench`: speed and memory figures, each measured against its target in one run."""
