"""``FixedSequence``: one constant sequence of CM actions, and the search that chooses it.

The reference row an agent must beat (issue 24): an open-loop policy that plays the same N CM
actions (N = the episode's ``max_actions``, 3) after every grasp, whatever it observes, named
"FixedCM". It satisfies :class:`affordance.policies.BaselinePolicy`; it is deterministic (the
generator is never read, so with the domain's deterministic physics one rollout per TAG labels
it) and has memory within an episode: :func:`affordance.rollouts.run_episode` calls
:meth:`FixedSequence.start_episode` before its first action, so an episode that ended early
(a drop) does not shift the next one. Asked for more actions than its sequence holds, it raises.

**The search** (:func:`search_sequence`) chooses the sequence among the 12^N from an evaluator
``score(sequences, rows) -> (len(sequences), 3)`` (mean success, drop, NGOM over ``rows``) that
the caller supplies (the train stage's evaluator rolls the sequences out from the run's *train*
TAGs, :mod:`domains.hooks.experiments.fixed_search`); every choice is ordered by success, then
fewer drops, then less NGOM, then the lower action indices (so ties break deterministically):

1. *repeat*: the 12 repeated sequences (a, a, a) on ``tags`` screening rows (drawn from the
   given rows with the seed);
2. *coordinate*: from the best so far, each position in turn takes each of the 12 actions with
   the others held (11 new sequences per position, on the same screening rows: paired
   comparisons), keeping the best; a sweep over every position is a round, up to ``rounds``
   rounds, stopping at a round that changes nothing;
3. *confirm*: the ``finalists`` best distinct sequences scored are rolled out from
   ``confirm_tags`` further rows (disjoint from the screening rows) and the one with the best
   record over both sets is chosen (this damps the selection noise of a small screening set).

Every sequence is scored once per row set (a cache), and the result
(:class:`SearchResult`) records each score as a table row, the rows used and the episodes
spent. :class:`FixedSearchConfig` holds the settings (``RunConfig.train.fixed`` overrides them).

**The file**: :meth:`FixedSequence.save` writes the core's checksummed archive
(:mod:`affordance.archive`, format ``gam-fixed-sequence``) holding the sequence, the action
names and a ``meta`` record (``actions``: "CM", ``observation``, ``gripper``, the search's
summary, ...): ``agents/FixedCM-s<seed>/policy.npz`` of a run, read back by
:meth:`FixedSequence.load`. The repr names the sequence.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from affordance.archive import read_archive, write_archive
from affordance.errors import DatasetError
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import HookDomainError, InvalidConfigError

__all__ = [
    "FIXED_CM",
    "FIXED_SEQUENCE_FORMAT",
    "FixedSearchConfig",
    "FixedSequence",
    "FixedSequenceError",
    "SearchResult",
    "cm_action_names",
    "fixed_sequence_dir",
    "is_fixed_sequence_file",
    "parse_sequence",
    "search_sequence",
]

FIXED_CM = "FixedCM"
"""The policy's name in a run (``label.policies``, ``train.agents``)."""
FIXED_SEQUENCE_FORMAT = "gam-fixed-sequence"
"""The archive format of a :class:`FixedSequence` file."""

Sequence_ = tuple[int, ...]
Scorer = Callable[[list[Sequence_], np.ndarray], np.ndarray]
"""``score(sequences, rows) -> (len(sequences), 3)``: mean success, drop and NGOM of each
sequence over ``rows`` (one episode per row)."""


class FixedSequenceError(HookDomainError, RuntimeError):
    """A fixed-sequence file cannot be read, or the policy was asked for more actions than it has."""


def cm_action_names() -> tuple[str, ...]:
    """The 12 CM action names in index order (+x, -x, +y, -y, +z, -z, +rx, -rx, +ry, -ry, +rz, -rz)."""
    from domains.hooks.sim.actions import CartesianActions

    return CartesianActions().names


def fixed_sequence_dir(run_dir: str | Path, seed: int) -> Path:
    """``run_dir/agents/FixedCM-s<seed>``: where the train stage writes the chosen sequence."""
    return Path(run_dir) / "agents" / f"{FIXED_CM}-s{int(seed)}"


def parse_sequence(spec: str | Sequence[int | str], names: Sequence[str] | None = None) -> Sequence_:
    """Action indices of ``spec``: indices, names (``"+rx"``) or a comma-separated string of either."""
    names = tuple(names or cm_action_names())
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    out = []
    for item in items:
        if isinstance(item, str) and item in names:
            out.append(names.index(item))
            continue
        try:
            index = int(item)
        except (TypeError, ValueError):
            index = -1
        if isinstance(item, bool) or not 0 <= index < len(names) or (not isinstance(item, str) and index != item):
            raise InvalidConfigError(f"a fixed sequence's action {item!r} is neither an index 0..{len(names) - 1} "
                                     f"nor one of {', '.join(names)}")
        out.append(index)
    if not out:
        raise InvalidConfigError("a fixed sequence needs at least one action")
    return tuple(out)


class FixedSequence:
    """The constant CM action sequence ``sequence`` (indices), one action per ``act`` (module
    docstring); ``deterministic``."""

    deterministic = True

    def __init__(self, sequence: Sequence[int | str] | str, name: str = FIXED_CM,
                 meta: Mapping[str, Any] | None = None) -> None:
        names = cm_action_names()
        self.sequence: Sequence_ = parse_sequence(sequence, names)
        self.action_names: tuple[str, ...] = tuple(names[i] for i in self.sequence)
        self.n_actions = len(names)
        if not isinstance(name, str) or not name:
            raise InvalidConfigError(f"a fixed sequence needs a non-empty name, got {name!r}")
        self._name = name
        self.meta: dict[str, Any] = {"actions": "CM", "observation": "world", **dict(meta or {})}
        self._t = 0

    @property
    def name(self) -> str:
        return self._name

    def start_episode(self) -> None:
        """Start an episode: the next ``act`` plays the sequence's first action."""
        self._t = 0

    def act(self, observation: Any, rng: np.random.Generator) -> int:
        if self._t >= len(self.sequence):
            raise FixedSequenceError(
                f"{self._name} {'/'.join(self.action_names)} was asked for action {self._t + 1} of an episode, "
                f"its sequence has {len(self.sequence)} (an episode longer than the sequence, or a caller that "
                "does not call start_episode() at each episode's start)")
        action = self.sequence[self._t]
        self._t += 1
        return action

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the policy (atomic, checksummed archive); returns the path."""
        manifest = {"format": FIXED_SEQUENCE_FORMAT, "format_version": 1, "policy_name": self._name,
                    "sequence": list(self.sequence), "action_names": list(self.action_names), "meta": self.meta}
        p = Path(path)
        write_archive(p, manifest, {"sequence": np.asarray(self.sequence, dtype=np.int64)})
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str], name: str | None = None) -> FixedSequence:
        """Read a file :meth:`save` wrote; ``name`` renames the policy (default: the recorded name)."""
        p = Path(path)
        try:
            manifest, arrays = read_archive(p, expected_format=FIXED_SEQUENCE_FORMAT, supported_versions=(1,))
        except DatasetError as err:
            raise FixedSequenceError(f"cannot load a fixed sequence from {str(p)!r}: {err}") from err
        seq = [int(i) for i in np.asarray(arrays.get("sequence", []))]
        if seq != list(manifest.get("sequence", [])):
            raise FixedSequenceError(f"{str(p)!r}: the sequence array {seq} and the manifest's "
                                     f"{manifest.get('sequence')} differ")
        policy = cls(seq, name=name or str(manifest.get("policy_name", FIXED_CM)), meta=manifest.get("meta", {}))
        if list(policy.action_names) != list(manifest.get("action_names", [])):
            raise FixedSequenceError(f"{str(p)!r} names the actions {manifest.get('action_names')}, which are "
                                     f"{list(policy.action_names)} in today's CM action space")
        return policy

    def __repr__(self) -> str:
        return (f"FixedSequence(name={self._name!r}, sequence={list(self.sequence)}, "
                f"actions={'/'.join(self.action_names)!r})")


def is_fixed_sequence_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an archive of :data:`FIXED_SEQUENCE_FORMAT` (a cheap look at its manifest)."""
    from affordance.archive import is_archive_of

    return is_archive_of(path, FIXED_SEQUENCE_FORMAT)


class FixedSearchConfig(FrozenConfig):
    """Settings of :func:`search_sequence` (module docstring); its cost is about
    ``tags * (12 + 33 * rounds) + finalists * confirm_tags`` episodes, fewer when a round
    changes nothing."""

    tags: int = Field(default=64, ge=1, description="screening rows every sequence of stages 1-2 is scored on")
    rounds: int = Field(default=2, ge=0, description="coordinate sweeps (each: every position x 12 actions)")
    finalists: int = Field(default=3, ge=1, description="best distinct sequences scored on the confirmation rows")
    confirm_tags: int = Field(default=128, ge=0, description="further rows (disjoint from the screening rows) "
                                                              "the finalists are scored on; 0: no confirmation")
    chunk_rows: int = Field(default=16, ge=1, description="rows per work item of the evaluator's executor")


@dataclass(frozen=True)
class SearchResult:
    """What :func:`search_sequence` chose and spent. ``table``: one record per (stage, sequence)
    scored: stage, sequence (indices and names), rows, success, drop, ngom; ``screen_rows`` and
    ``confirm_rows`` the rows each set used; ``episodes`` every episode rolled out."""

    sequence: Sequence_
    names: tuple[str, ...]
    success: float  # over the screening and confirmation rows together (what chose it)
    drop: float
    ngom: float
    table: list[dict[str, Any]] = field(default_factory=list)
    screen_rows: tuple[int, ...] = ()
    confirm_rows: tuple[int, ...] = ()
    episodes: int = 0
    seed: int = 0
    config: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The record a policy file keeps (the table and the rows are left out)."""
        return {"sequence": list(self.sequence), "names": list(self.names), "success": self.success,
                "drop": self.drop, "ngom": self.ngom, "episodes": self.episodes,
                "tags": len(self.screen_rows) + len(self.confirm_rows), "screen_tags": len(self.screen_rows),
                "confirm_tags": len(self.confirm_rows), "seed": self.seed, "config": self.config,
                "scored": len(self.table)}


def _key(seq: Sequence_, y: np.ndarray) -> tuple[Any, ...]:
    """Sort key, best first: higher success, fewer drops, less NGOM, lower indices."""
    return (-float(y[0]), float(y[1]), float(y[2]), seq)


def search_sequence(score: Scorer, rows: Sequence[int] | np.ndarray, *, length: int = 3, n_actions: int = 12,
                    config: FixedSearchConfig | None = None, seed: int = 0,
                    names: Sequence[str] | None = None) -> SearchResult:
    """Choose the best constant sequence of ``length`` actions among ``n_actions`` with the
    evaluator ``score`` over ``rows`` (module docstring); seeded by ``seed``, and the same for
    the same evaluator, rows and seed. Only ``rows`` are ever passed to ``score``."""
    cfg = config or FixedSearchConfig()
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
        raise InvalidConfigError(f"a fixed sequence needs length >= 1, got {length!r}")
    if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 1:
        raise InvalidConfigError(f"the search needs n_actions >= 1, got {n_actions!r}")
    pool = np.unique(np.asarray(rows, dtype=np.int64))
    if pool.size == 0:
        raise InvalidConfigError("the fixed-sequence search got no rows to score sequences on")
    labels = tuple(names) if names is not None else tuple(str(a) for a in range(n_actions))
    if len(labels) != n_actions:
        raise InvalidConfigError(f"{len(labels)} action names for {n_actions} actions")
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 24])).permutation(pool)
    screen = np.sort(order[:cfg.tags])
    confirm = np.sort(order[cfg.tags:cfg.tags + cfg.confirm_tags])
    scores: dict[str, dict[Sequence_, np.ndarray]] = {"screen": {}, "confirm": {}}
    table: list[dict[str, Any]] = []
    episodes = 0

    def scored(stage: str, which: str, seqs: list[Sequence_]) -> None:
        nonlocal episodes
        cache, use = scores[which], screen if which == "screen" else confirm
        todo = list(dict.fromkeys(s for s in seqs if s not in cache))
        if not todo:
            return
        Y = np.asarray(score(todo, use), dtype=np.float64)
        if Y.shape != (len(todo), 3) or not np.all(np.isfinite(Y)):
            raise InvalidConfigError(f"the evaluator returned {Y.shape} for {len(todo)} sequences, "
                                     "expected finite (sequences, 3): success, drop, ngom")
        episodes += len(todo) * use.size
        for s, y in zip(todo, Y, strict=True):
            cache[s] = y
            table.append({"stage": stage, "rows": which, "n_rows": int(use.size), "sequence": list(s),
                          "names": "/".join(labels[a] for a in s), "success": float(y[0]), "drop": float(y[1]),
                          "ngom": float(y[2])})

    def best(seqs: list[Sequence_], which: str = "screen") -> Sequence_:
        return min(seqs, key=lambda s: _key(s, scores[which][s]))

    repeats = [(a,) * length for a in range(n_actions)]
    scored("repeat", "screen", repeats)
    current = best(repeats)
    for r in range(cfg.rounds):
        start = current
        for pos in range(length):
            cands = [(*current[:pos], a, *current[pos + 1:]) for a in range(n_actions)]
            scored(f"coordinate {r + 1}", "screen", cands)
            current = best(cands)
        if current == start:
            break
    screened = sorted(scores["screen"], key=lambda s: _key(s, scores["screen"][s]))
    finalists = screened[:cfg.finalists]
    if confirm.size:
        scored("confirm", "confirm", finalists)

    def pooled(s: Sequence_) -> np.ndarray:
        n_s, n_c = screen.size, confirm.size if s in scores["confirm"] else 0
        y = scores["screen"][s] * n_s
        if n_c:
            y = y + scores["confirm"][s] * n_c
        return np.asarray(y / (n_s + n_c))

    chosen = min(finalists, key=lambda s: _key(s, pooled(s)))
    y = pooled(chosen)
    return SearchResult(sequence=chosen, names=tuple(labels[a] for a in chosen), success=float(y[0]),
                        drop=float(y[1]), ngom=float(y[2]), table=table,
                        screen_rows=tuple(int(i) for i in screen), confirm_rows=tuple(int(i) for i in confirm),
                        episodes=episodes, seed=int(seed), config=cfg.model_dump(mode="json"))
