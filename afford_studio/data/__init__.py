"""Demonstration recording, the zarr replay store and the window sampler."""
