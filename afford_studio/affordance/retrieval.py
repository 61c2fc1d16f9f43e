"""Retrieval: cosine similarity of appearance features among the memory entries of the same task."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from afford_studio.affordance.memory import AffordanceMemory, MemoryEntry
from afford_studio.errors import AffordStudioError
from afford_studio.perception.features import make_crop


@dataclass
class Retrieved:
    entry: MemoryEntry
    score: float  # cosine similarity in [-1, 1]

    @property
    def id(self) -> str:
        return self.entry.id


class NoMemoryForTask(AffordStudioError, LookupError):
    """The memory holds no usable entry of the requested task."""


def embed_scene(encoder, color: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Appearance feature z of an object crop (pasted on white)."""
    crop, _ = make_crop(color, mask, size=getattr(encoder, "crop_size", 224))
    return encoder.embed([crop])[0]


def retrieve(memory: AffordanceMemory, task: str, z: np.ndarray, encoder, k: int = 5,
             exclude: set[str] | None = None) -> list[Retrieved]:
    """Top-``k`` entries of ``task`` by cosine similarity to ``z`` (best first)."""
    entries, Z = memory.features(encoder, task)
    if exclude:
        keep = [i for i, e in enumerate(entries) if e.id not in exclude]
        entries, Z = [entries[i] for i in keep], Z[keep]
    if not entries:
        known = ", ".join(memory.tasks()) or "none"
        raise NoMemoryForTask(f"the memory has no usable entry for task {task!r} (tasks: {known})")
    zn = z / max(np.linalg.norm(z), 1e-12)
    Zn = Z / np.maximum(np.linalg.norm(Z, axis=1, keepdims=True), 1e-12)
    s = Zn @ zn
    order = np.argsort(-s, kind="stable")[:k]
    return [Retrieved(entries[i], float(s[i])) for i in order]
