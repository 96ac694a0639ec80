"""Scene-level train / validation / test split of a TAG dataset.

Every TAG of a scene lands in the same split, so no later stage sees a test scene's hooks in
training. A scene's split is the core's hash-stable group split
(:func:`affordance.splits.group_assignment`) with the scene id as the group: a pure function of
the id, the split seed and the fractions,

    u(i) = int(sha256(f"gam-split:{seed}:{i}")[:8], big-endian) / 2**64      in [0, 1)
    split(i) = train if u < f_train, validation if u < f_train + f_validation, else test

so it needs no table, does not depend on which scenes were collected or in what order, and a
dataset grown later keeps every earlier scene in its split. The fractions and seed are written
in the dataset manifest when the dataset is created and cannot change afterwards.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, model_validator

from affordance.splits import group_assignment
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError

__all__ = ["SPLITS", "SplitConfig", "assign_splits", "split_index"]

SPLITS = ("train", "validation", "test")
"""Split names; :func:`assign_splits` returns their indices into this tuple."""


class SplitConfig(FrozenConfig):
    """Fractions of scenes per split (summing to 1) and the seed of the hash."""

    train: float = Field(0.6, ge=0.0, le=1.0, description="fraction of scenes for MAP training")
    validation: float = Field(0.2, ge=0.0, le=1.0,
                              description="fraction of scenes for validation (early stopping)")
    test: float = Field(0.2, ge=0.0, le=1.0, description="fraction of scenes held out for evaluation")
    seed: int = Field(0, ge=0, description="seed of the scene hash")

    @classmethod
    def leaving_test(cls, train: float, validation: float, seed: int = 0) -> SplitConfig:
        """The split with these train and validation fractions, the rest test."""
        return cls(train=train, validation=validation, test=round(1.0 - train - validation, 12),
                   seed=seed)

    @model_validator(mode="after")
    def _sum_to_one(self) -> SplitConfig:
        total = self.train + self.validation + self.test
        if abs(total - 1.0) > 1e-9:
            raise ValueError(
                f"split fractions must sum to 1, got train {self.train} + validation "
                f"{self.validation} + test {self.test} = {total}"
            )
        return self


def assign_splits(scene_ids: np.ndarray, config: SplitConfig) -> np.ndarray:
    """Split index (0 train, 1 validation, 2 test; see :data:`SPLITS`) of each scene: (n,) int8."""
    ids = np.asarray(scene_ids, dtype=np.int64).reshape(-1)
    fractions = (config.train, config.validation, config.test)
    return group_assignment(ids, fractions, config.seed).astype(np.int8)


def split_index(name: str) -> int:
    """Index of split ``name`` in :data:`SPLITS`; raises InvalidConfigError naming the choices."""
    try:
        return SPLITS.index(name)
    except ValueError:
        raise InvalidConfigError(
            f"unknown split {name!r}; expected one of {', '.join(map(repr, SPLITS))}"
        ) from None
