"""Procedural articulated objects (scene-synthesizer) with part annotations, and the task splits."""
