"""A run folder with its TAG features recomputed: ``gam features --run SRC --out DST``.

The TAG dataset is converted by :func:`~domains.hooks.grasping.refeaturize.refeaturize_tags`
(same rows, states and splits; new ``features``). The outcome labels of ``SRC/labels`` do not
depend on the features (a rollout starts from the recorded post-grasp state), so each is
rewritten with its inputs rebuilt from the new dataset and its outcomes, groups, metadata and
extras as they were: the labelling stage then accepts them as finished, and no rollout is
repeated. The trained agents (``agents/``, links kept as links) and ``config.json`` are copied;
the run's configuration is read first (a ``config.json`` that does not load, or whose task is
not the TAGs', is refused before anything is written).
Nothing downstream of the labels (MAPs, evaluation, report, studies) is copied: those depend on
the features and are recomputed by the next ``gam run`` or study on ``DST``.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.labels import load_tags
from domains.hooks.grasping.features import HeightMapConfig
from domains.hooks.grasping.refeaturize import refeaturize_tags

__all__ = ["RefeaturizedRun", "refeaturize_run"]


@dataclass(frozen=True)
class RefeaturizedRun:
    """What :func:`refeaturize_run` wrote: the folder, its TAG count and feature size, and the
    label files converted."""

    path: Path
    rows: int
    feature_dim: int
    labels: tuple[str, ...]


def refeaturize_run(source: str | Path, out: str | Path, features: HeightMapConfig, *,
                    progress: bool = True) -> RefeaturizedRun:
    """Convert run folder ``source`` into ``out`` with ``features`` (module docstring)."""
    src, dst = Path(source), Path(out)
    if not (src / "tags" / "manifest.json").exists():
        raise InvalidConfigError(f"{str(src)!r} is not a run folder with a TAG dataset (no tags/manifest.json)")
    if (src / "config.json").exists():
        from domains.hooks.experiments.agents_study import run_settings
        from domains.hooks.grasping.dataset import TAGDataset

        run_settings(src, TAGDataset.open(src / "tags").manifest.task)  # the run's config, of the TAGs' task
    summary = refeaturize_tags(src / "tags", dst / "tags", features, progress=progress)
    table = load_tags(dst / "tags")
    converted = []
    for path in sorted((src / "labels").glob("*.npz")) if (src / "labels").is_dir() else []:
        labels = AffordanceDataset.load(path)
        rows = np.asarray(labels.extras["row"], dtype=np.int64)
        if rows.size and (rows.min() < 0 or rows.max() >= len(table)
                          or not np.array_equal(np.asarray(labels.groups), table.scene_ids[rows])):
            raise InvalidConfigError(f"{path} does not label the rows of {src / 'tags'} (rows or scenes differ)")
        new = AffordanceDataset(table.inputs[rows], labels.Y, labels.measurements, groups=labels.groups,
                                metadata={**labels.metadata, "features_recomputed_from": src.name},
                                extras=labels.extras)
        (dst / "labels").mkdir(parents=True, exist_ok=True)
        new.save(dst / "labels" / path.name)
        converted.append(path.stem)
    if (src / "agents").is_dir() and not (dst / "agents").exists():
        shutil.copytree(src / "agents", dst / "agents", symlinks=True)
    if (src / "config.json").exists() and not (dst / "config.json").exists():
        shutil.copy2(src / "config.json", dst / "config.json")
    return RefeaturizedRun(path=dst, rows=summary.rows, feature_dim=summary.feature_dim, labels=tuple(converted))
