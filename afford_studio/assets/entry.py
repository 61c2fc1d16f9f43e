"""``CatalogEntry``: one object of a task's split (category, seed, split, target part), the unit every split
table, benchmark and family draw yields. Its own module so that the split tables (``assets/splits.py``) and
the families (``assets/families.py``) both build entries without importing each other."""

from __future__ import annotations

from dataclasses import asdict, dataclass

EXTRA_TRAIN = "extra_train"  # the extended protocol's added training objects (collect / memory only, never evaluated)
SCALED_TRAIN = "scaled_train"  # the scaled protocol's further training instances (collect / memory only, never evaluated)
FAMILY_TRAIN = "family_train"  # the families protocol's training instances of families (collect / memory only)
HANDLE_TRAIN = "handle_train"  # training instances of handle constructions no other training generator builds
TRAIN_ONLY_SPLITS = (EXTRA_TRAIN, SCALED_TRAIN, FAMILY_TRAIN, HANDLE_TRAIN)  # splits that name training objects and are never evaluated


@dataclass(frozen=True)
class CatalogEntry:
    """One object of a task split: ``(category, seed)`` builds it, ``part`` is the target part name."""

    task: str
    category: str
    seed: int
    split: str  # "seen_instance" (= training objects) | "unseen_instance" | "unseen_category" | one of TRAIN_ONLY_SPLITS
    part: str

    @property
    def is_train(self) -> bool:
        return self.split == "seen_instance" or self.split in TRAIN_ONLY_SPLITS

    @property
    def object_id(self) -> str:
        return f"{self.category}-{self.seed}"

    def to_dict(self) -> dict:
        return asdict(self)
