"""`trackshift up` and `trackshift sweep`: running experiments, their run directories and the
processes that do the work."""
