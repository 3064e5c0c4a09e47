"""The CLI's tools beside running and reporting: benchmarks, a Zenoh router, the Rerun
viewer, a preset's description."""
