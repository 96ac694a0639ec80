"""Every loader, every kind of damage: the library's own error, or exactly what was saved.

For each archive kind the library writes (datasets plain and compressed, the MLP predictor,
the ensemble, the gradient-boosting predictor) a small archive is saved once, then damaged:

- truncated at an offset from every region of the zip (each entry's local header, its data,
  the central directory, the end record) and at offsets hypothesis draws;
- one byte xor-ed with a non-zero mask, anywhere in the file;
- junk appended or prepended;
- the manifest hand-edited: every node replaced by a value of another JSON type, every
  object key removed, plus the structural edits seen in the field (``"arrays"`` not an
  object, a measurement that is a string, bounds of length 3, ``history: null``);
- the manifest edited so that it stays well typed but says something else (measurements
  swapped or renamed, a value head turned into a probability, bounds changed, the class
  renamed, ``metadata.policy`` changed): the manifest digest refuses every edit.

Each manifest edit is also made to a file of archive version 1 (the digest keys removed, as
files written before the digest have them): the loaders' own type and consistency checks
must still refuse what they can see, with a LegacyArchiveWarning for the old file.

The oracle: ``load`` raises an :class:`~affordance.errors.AffordanceError`, or returns an
object equal to the saved one (same arrays, parameters, fitted state and predictions). The
free-form ``metadata`` of a dataset is not edited node by node (any JSON is valid there; the
digest covers it, tested by the ``metadata.policy`` edit).
"""

from __future__ import annotations

import io
import json
import warnings
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from affordance.data import AffordanceDataset
from affordance.errors import (
    AffordanceError,
    DatasetIntegrityError,
    InvalidInputError,
    LegacyArchiveWarning,
)
from affordance.measurements import Measurement

MS = [Measurement("success", kind="probability"),
      Measurement("ngom", kind="value", unit="m", bounds=(0.0, 10.0))]
_RNG = np.random.default_rng(0)
X = _RNG.normal(size=(16, 3))
Y = np.column_stack([_RNG.random(16), 10 * _RNG.random(16)])  # ngom spans its bounds (0, 10)


@dataclass(frozen=True)
class Kind:
    name: str
    blob: bytes
    load: Callable[[Path], Any]
    same: Callable[[Any], bool]

    def __repr__(self) -> str:  # hypothesis prints the fixture on failure: not the whole archive
        return f"Kind({self.name!r}, {len(self.blob)} bytes)"


def _nan_equal(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True))


def _params_equal(a: Any, b: Any) -> bool:
    pa, pb = a.get_params(deep=False), b.get_params(deep=False)
    if set(pa) != set(pb):
        return False
    for k in pa:
        va, vb = pa[k], pb[k]
        if k == "measurements":
            if tuple(va) != tuple(vb):
                return False
        elif k == "base":
            if not _params_equal(va, vb):
                return False
        elif repr(va) != repr(vb) or type(va) is not type(vb):
            return False
    return True


def _dataset_kind(compress: bool, tmp: Path) -> Kind:
    ds = AffordanceDataset(X, Y, MS, groups=np.arange(16) % 4, metadata={"policy": "random", "seed": 3},
                           extras={"Y_std": np.full((16, 2), 0.25)})
    path = ds.save(tmp / f"ds{int(compress)}", compress=compress)

    def same(back: AffordanceDataset) -> bool:
        return (np.array_equal(back.X, ds.X) and np.array_equal(back.Y, ds.Y)
                and back.groups is not None and ds.groups is not None
                and back.groups.dtype == ds.groups.dtype and np.array_equal(back.groups, ds.groups)
                and back.extras.keys() == ds.extras.keys()
                and all(np.array_equal(back.extras[k], v) and back.extras[k].dtype == v.dtype
                        for k, v in ds.extras.items())
                and back.measurements == ds.measurements and back.metadata == ds.metadata)

    return Kind(f"dataset(compress={compress})", path.read_bytes(), AffordanceDataset.load, same)


def _fitted_state_equal(a: Any, b: Any) -> bool:
    return (a.n_features_in_ == b.n_features_in_ and a.best_step_ == b.best_step_
            and a.n_steps_ == b.n_steps_ and a.random_state_ == b.random_state_
            and a.history_.keys() == b.history_.keys()
            and all(_nan_equal(a.history_[k], b.history_[k]) for k in a.history_)
            and np.array_equal(a.value_mean_, b.value_mean_) and np.array_equal(a.value_scale_, b.value_scale_))


def _mlp_kind(tmp: Path) -> Kind:
    from affordance.mlp import MLPAffordancePredictor

    est = MLPAffordancePredictor(MS, hidden_sizes=(3,), max_steps=4, batch_size=8, eval_every=2,
                                 validation_fraction=0.25, random_state=0).fit(X, Y)
    ref = est.predict(X)

    def same(back: Any) -> bool:
        return (type(back) is MLPAffordancePredictor and _params_equal(back, est)
                and _fitted_state_equal(back, est) and np.array_equal(back.predict(X), ref))

    return Kind("mlp", est.save(tmp / "mlp").read_bytes(), MLPAffordancePredictor.load, same)


def _ensemble_kind(tmp: Path) -> Kind:
    from affordance.ensemble import EnsembleAffordancePredictor
    from affordance.mlp import MLPAffordancePredictor

    base = MLPAffordancePredictor(MS, hidden_sizes=(2,), max_steps=2, batch_size=8, eval_every=1,
                                  validation_fraction=0.25)
    ens = EnsembleAffordancePredictor(base, n_members=2, random_state=0).fit(X, Y)
    ref = ens.predict_samples(X)

    def same(back: Any) -> bool:
        return (type(back) is EnsembleAffordancePredictor and _params_equal(back, ens)
                and back.member_seeds_ == ens.member_seeds_ and len(back.members_) == 2
                and all(_params_equal(a, b) and _fitted_state_equal(a, b)
                        for a, b in zip(back.members_, ens.members_, strict=True))
                and np.array_equal(back.predict_samples(X), ref))

    return Kind("ensemble", ens.save(tmp / "ens").read_bytes(), EnsembleAffordancePredictor.load, same)


def _boosting_kind(tmp: Path) -> Kind:
    from affordance.boosting import GradientBoostingAffordancePredictor

    est = GradientBoostingAffordancePredictor(MS, max_iter=3, max_leaf_nodes=3, min_samples_leaf=2,
                                              validation_fraction=0.25, random_state=0, n_threads=1).fit(X, Y)
    ref = est.predict(X)

    def same(back: Any) -> bool:
        return (type(back) is GradientBoostingAffordancePredictor and _params_equal(back, est)
                and back.n_features_in_ == est.n_features_in_ and back.random_state_ == est.random_state_
                and np.array_equal(back.n_iter_, est.n_iter_)
                and all(a.fields.keys() == b.fields.keys() and all(np.array_equal(a.fields[k], b.fields[k]) for k in a.fields)
                        and np.array_equal(a.offsets, b.offsets) and a.baseline == b.baseline
                        for a, b in zip(back.trees_, est.trees_, strict=True))
                and np.array_equal(back.predict(X), ref))

    return Kind("boosting", est.save(tmp / "gb").read_bytes(), GradientBoostingAffordancePredictor.load, same)


def _conv_kind(tmp: Path) -> Kind:
    from affordance.conv import ConvAffordancePredictor

    est = ConvAffordancePredictor(MS, image_shape=(1, 2), channels=(2,), hidden_sizes=(3,), max_steps=4, batch_size=8,
                                  eval_every=2, validation_fraction=0.25, random_state=0).fit(X, Y)
    ref = est.predict(X)

    def same(back: Any) -> bool:
        return (type(back) is ConvAffordancePredictor and _params_equal(back, est)
                and _fitted_state_equal(back, est) and np.array_equal(back.predict(X), ref))

    return Kind("conv", est.save(tmp / "conv").read_bytes(), ConvAffordancePredictor.load, same)


def _any_predictor_kind(tmp: Path) -> Kind:
    """``affordance.load_predictor`` (reads the manifest's format first) on the MLP's file."""
    from affordance import load_predictor

    mlp = _mlp_kind(tmp)
    return Kind("load_predictor", mlp.blob, load_predictor, mlp.same)


KIND_NAMES = ["dataset(compress=False)", "dataset(compress=True)", "mlp", "ensemble", "boosting", "conv",
              "load_predictor"]


@pytest.fixture(scope="module")
def kinds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Kind]:
    tmp = tmp_path_factory.mktemp("archives")
    out = [_dataset_kind(False, tmp), _dataset_kind(True, tmp), _mlp_kind(tmp), _ensemble_kind(tmp),
           _boosting_kind(tmp), _conv_kind(tmp), _any_predictor_kind(tmp)]
    return {k.name: k for k in out}


def check_damaged(kind: Kind, data: bytes, where: Path) -> str:
    """Write ``data``, load it: "error" (own error), "same" (identical) or "differs" (loaded
    without an error but not what was saved: a failure for every caller); a foreign error
    fails the test. A LegacyArchiveWarning (a version-1 file) is expected, not an error."""
    path = where / "damaged"
    path.write_bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LegacyArchiveWarning)
            back = kind.load(path)
    except AffordanceError:
        return "error"
    except Exception as exc:  # a foreign error escaped: the bug this file is about
        pytest.fail(f"{kind.name}: load raised a foreign {type(exc).__name__}: {exc}")
    return "same" if kind.same(back) else "differs"


# ---------------------------------------------------------------------------- byte damage


def region_offsets(blob: bytes) -> list[int]:
    """Offsets from every region of the zip: first, middle and last byte of each entry's local
    header, of its data, of the central directory and of the end record."""
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        infos = zf.infolist()
        cd_start = zf.start_dir
    bounds: list[tuple[int, int]] = []
    for info in infos:
        h = info.header_offset
        header_len = 30 + len(info.filename.encode()) + len(info.extra)
        bounds += [(h, h + header_len), (h + header_len, h + header_len + info.compress_size)]
    eocd = blob.rfind(b"PK\x05\x06")
    bounds += [(cd_start, eocd), (eocd, len(blob))]
    out = {0, 1, len(blob) - 1}
    for lo, hi in bounds:
        if hi > lo:
            out |= {lo, (lo + hi) // 2, hi - 1}
    return sorted(out)


@pytest.mark.parametrize("name", KIND_NAMES)
def test_truncation_in_every_region(name: str, kinds: dict[str, Kind], tmp_path: Path) -> None:
    kind = kinds[name]
    outcomes = {cut: check_damaged(kind, kind.blob[:cut], tmp_path) for cut in region_offsets(kind.blob)}
    assert all(v == "error" for v in outcomes.values()), f"a truncated file loaded: {outcomes}"


@pytest.mark.parametrize("name", KIND_NAMES)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_byte_damage(name: str, kinds: dict[str, Kind], tmp_path: Path, data: st.DataObject) -> None:
    kind = kinds[name]
    n = len(kind.blob)
    how = data.draw(st.sampled_from(["truncate", "flip", "append", "prepend"]))
    if how == "truncate":
        damaged = kind.blob[: data.draw(st.integers(0, n - 1))]
    elif how == "flip":
        buf = bytearray(kind.blob)
        buf[data.draw(st.integers(0, n - 1))] ^= data.draw(st.integers(1, 255))
        damaged = bytes(buf)
    else:
        junk = data.draw(st.binary(min_size=1, max_size=64))
        damaged = kind.blob + junk if how == "append" else junk + kind.blob
    outcome = check_damaged(kind, damaged, tmp_path)
    assert outcome == "error" if how == "truncate" else outcome != "differs", (how, outcome)


@pytest.mark.parametrize("name", KIND_NAMES)
def test_flips_across_each_entry_are_caught(name: str, kinds: dict[str, Kind], tmp_path: Path) -> None:
    """A flip inside a stored entry's data never loads silently (the CRC-32 and the SHA-256
    catch it). In a deflated entry a flip may hit bits the decoder ignores (padding after the
    final block); the content is then intact, and loading it is right."""
    kind = kinds[name]
    with zipfile.ZipFile(io.BytesIO(kind.blob)) as zf:
        infos = zf.infolist()
    for info in infos:
        start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
        for pos in range(start, start + info.compress_size, max(1, info.compress_size // 7)):
            buf = bytearray(kind.blob)
            buf[pos] ^= 0x5A
            outcome = check_damaged(kind, bytes(buf), tmp_path)
            allowed = {"error"} if info.compress_type == zipfile.ZIP_STORED else {"error", "same"}
            assert outcome in allowed, (info.filename, pos, outcome)


# ---------------------------------------------------------------------------- manifest edits


def _rezip(blob: bytes, manifest: Any) -> bytes:
    """The archive with its manifest replaced (the arrays and their checksums kept)."""
    src = zipfile.ZipFile(io.BytesIO(blob))
    out = io.BytesIO()
    with src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            payload = json.dumps(manifest).encode() if info.filename == "manifest.json" else src.read(info)
            dst.writestr(info.filename, payload)
    return out.getvalue()


def _manifest(blob: bytes) -> Any:
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        return json.loads(zf.read("manifest.json"))


Path_ = tuple[str | int, ...]


def _nodes(value: Any, path: Path_ = ()) -> Iterator[tuple[Path_, Any]]:
    if path:
        yield path, value
    if path[:1] == ("metadata",):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _nodes(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _nodes(v, (*path, i))


def _json_class(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "number"
    return type(v).__name__


_REPLACEMENTS: tuple[Any, ...] = (None, True, 0, -1, 2.5, "x", [], [1, 2, 3], {}, {"a": 1})


def _set(doc: Any, path: Path_, value: Any) -> Any:
    doc = json.loads(json.dumps(doc))
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return doc


def _delete(doc: Any, path: Path_) -> Any:
    doc = json.loads(json.dumps(doc))
    node = doc
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]
    return doc


def _valid_alternative(path: Path_, new: Any) -> bool:
    """Values of another JSON type the format allows at ``path`` (they load what they say)."""
    if path[-1] in ("bounds",) or (len(path) > 2 and path[-3] == "history"):
        return new is None  # default bounds; a NaN loss
    if path[-1] in ("random_state", "n_threads", "max_leaf_nodes", "max_depth", "max_steps", "max_epochs",
                    "eval_every"):  # int or None
        return new is None or (isinstance(new, int) and not isinstance(new, bool) and new >= 0)
    return False


_ARCHIVE_KEYS = ("archive_version", "manifest_sha256")


def _as_version_1(doc: Any) -> Any:
    """A manifest as the library wrote it before the digest: no archive keys; no
    ``max_epochs`` among a network's params; no ``class``/``base_class`` in an ensemble's."""
    doc = json.loads(json.dumps(doc))
    for key in _ARCHIVE_KEYS:
        doc.pop(key, None)
    if doc.get("format") == "gam.ensemble_affordance_predictor":
        doc.pop("class")
        doc.pop("base_class")
        for params in [doc["base_params"], *(m["params"] for m in doc["members"])]:
            params.pop("max_epochs")
    elif isinstance(doc.get("params"), dict):
        doc["params"].pop("max_epochs", None)
    return doc


def manifest_edits(blob: bytes) -> Iterator[tuple[str, Any]]:
    """(description, edited manifest): every node to each value of another JSON type that the
    format does not allow there, every key removed."""
    doc = _manifest(blob)
    for path, value in _nodes(doc):
        # An ensemble's members and base hold the MLP's params/fitted layout, which the "mlp"
        # kind edits node by node: here only their outer levels, and one member's arrays.
        if (path[0] in ("members", "base_params") and len(path) > 3) or (
            len(path) > 1 and path[0] == "arrays" and str(path[1]).startswith("member1.")
        ):
            continue
        for new in _REPLACEMENTS:
            if _json_class(new) != _json_class(value) and not _valid_alternative(path, new):
                yield f"{path} = {new!r}", _set(doc, path, new)
        if isinstance(path[-1], str):
            yield f"del {path}", _delete(doc, path)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 1])
@pytest.mark.parametrize("name", KIND_NAMES)
def test_every_wrong_type_in_the_manifest_is_an_own_error(name: str, version: int, kinds: dict[str, Kind],
                                                          tmp_path: Path) -> None:
    """Version 2 (the digest refuses every edit) and version 1 (no digest: the loaders' own
    checks must refuse every wrong type and every missing key)."""
    kind = kinds[name]
    blob = kind.blob if version == 2 else _rezip(kind.blob, _as_version_1(_manifest(kind.blob)))
    outcomes = {what: check_damaged(kind, _rezip(blob, doc), tmp_path) for what, doc in manifest_edits(blob)}
    assert len(outcomes) > 50
    # Every edit here changes a value's type or removes a key: none may load silently.
    silent = sorted(f"{what}: {v}" for what, v in outcomes.items() if v != "error")
    assert silent == [], f"edits that loaded without an error: {silent}"


def _first_path(doc: Any, key: str) -> Path_:
    for path, _ in _nodes(doc):
        if path[-1] == key:
            return path
    raise AssertionError(f"no {key!r} in the manifest")


@pytest.mark.parametrize("name", KIND_NAMES)
@pytest.mark.parametrize("edit", ["arrays_not_object", "measurement_is_string", "bounds_of_three",
                                  "history_null", "nan_literal"])
def test_field_reports_of_bad_manifests(name: str, edit: str, kinds: dict[str, Kind], tmp_path: Path) -> None:
    kind = kinds[name]
    doc = _manifest(kind.blob)
    if edit == "arrays_not_object":
        doc["arrays"] = [1, 2]
    elif edit == "measurement_is_string":
        path = _first_path(doc, "measurements")
        doc = _set(doc, (*path, 0), "success")
    elif edit == "bounds_of_three":
        path = _first_path(doc, "bounds")
        doc = _set(doc, path, [0, 1, 2])
    elif edit == "history_null":
        if name.startswith("dataset") or name == "boosting":
            pytest.skip("no training history in this archive")
        doc = _set(doc, _first_path(doc, "history"), None)
    else:
        text = json.dumps(doc).replace('"format_version": 1', '"format_version": NaN')
        damaged = _rezip(kind.blob, {})
        with zipfile.ZipFile(io.BytesIO(damaged)) as zf:
            entries = {i.filename: zf.read(i) for i in zf.infolist()}
        entries["manifest.json"] = text.encode()
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w") as zw:
            for k, v in entries.items():
                zw.writestr(k, v)
        assert check_damaged(kind, out.getvalue(), tmp_path) == "error"
        return
    assert check_damaged(kind, _rezip(kind.blob, doc), tmp_path) == "error"


def test_the_oracle_accepts_an_undamaged_file(kinds: dict[str, Kind], tmp_path: Path) -> None:
    """The "same" comparison is not vacuous: the untouched file and a rezipped copy load as saved."""
    for kind in kinds.values():
        assert check_damaged(kind, kind.blob, tmp_path) == "same"
        assert check_damaged(kind, _rezip(kind.blob, _manifest(kind.blob)), tmp_path) == "same"


# ---------------------------------------------------------------------------- edits that keep the types


def _measurement_lists(doc: Any) -> list[list[Any]]:
    """Every list of measurements in a manifest (an ensemble has one per member and the base)."""
    return [node for path, node in _nodes(doc) if path[-1] == "measurements"]


def _edit_measurements(doc: Any, change: Callable[[list[Any]], None]) -> Any:
    doc = json.loads(json.dumps(doc))
    for ms in _measurement_lists(doc):
        change(ms)
    return doc


def _swap(ms: list[Any]) -> None:
    ms[0], ms[1] = ms[1], ms[0]


def _rename(ms: list[Any]) -> None:
    ms[0]["name"] = "renamed"


def _to_probability(ms: list[Any]) -> None:  # ngom, a value head, declared a probability
    ms[1]["kind"], ms[1]["bounds"] = "probability", [0.0, 1.0]


def _narrower_bounds(ms: list[Any]) -> None:
    ms[1]["bounds"] = [0.0, 5.0]


def _duplicate(ms: list[Any]) -> None:
    ms[1]["name"] = ms[0]["name"]


_OTHER_CLASS = {"MLPAffordancePredictor": "ConvAffordancePredictor",
                "ConvAffordancePredictor": "MLPAffordancePredictor",
                "GradientBoostingAffordancePredictor": "MLPAffordancePredictor"}


def semantic_edit(doc: Any, edit: str) -> Any | None:
    """The manifest with one well-typed field changed, or None if the archive has no such field."""
    if edit in ("swap", "rename", "to_probability", "narrower_bounds", "duplicate"):
        change = {"swap": _swap, "rename": _rename, "to_probability": _to_probability,
                  "narrower_bounds": _narrower_bounds, "duplicate": _duplicate}[edit]
        return _edit_measurements(doc, change)
    if edit == "class":
        key = "base_class" if "base_class" in doc else "class"
        if key not in doc:
            return None
        return _set(doc, (key,), _OTHER_CLASS[doc[key]])
    assert edit == "metadata_policy"
    if "metadata" not in doc:
        return None
    return _set(doc, ("metadata", "policy"), "CM")


SEMANTIC_EDITS = ["swap", "rename", "to_probability", "narrower_bounds", "duplicate", "class", "metadata_policy"]
_NETWORKS = {"mlp", "conv", "ensemble", "load_predictor"}
_DATASETS = {"dataset(compress=False)", "dataset(compress=True)"}
CAUGHT_WITHOUT_DIGEST: dict[str, set[str]] = {
    # what the loaders' consistency checks see in a version-1 file, where no digest helps:
    "swap": _NETWORKS | _DATASETS,  # a probability head's stored scale (0, 1) / Y beyond [0, 1]
    "to_probability": _NETWORKS | _DATASETS,  # a value head's normalisation / Y beyond [0, 1]
    "narrower_bounds": _DATASETS,  # Y beyond the new bounds
    "duplicate": set(KIND_NAMES),  # names must be unique
    "class": {"mlp", "conv", "boosting", "load_predictor"},  # the class recorded must be the one loading
}


def _has_field(name: str, edit: str) -> bool:
    """Whether the archive kind has the field the edit changes (only datasets have metadata,
    only predictors a class)."""
    if edit == "metadata_policy":
        return name in _DATASETS
    return edit != "class" or name not in _DATASETS


@pytest.mark.parametrize(("name", "edit"), [(n, e) for n in KIND_NAMES for e in SEMANTIC_EDITS if _has_field(n, e)])
def test_a_well_typed_manifest_edit_is_refused(name: str, edit: str, kinds: dict[str, Kind], tmp_path: Path) -> None:
    """Issue 21 item 6: measurements swapped or renamed, a value head made a probability, bounds
    changed, the class renamed, a labels file's policy changed: each loaded and predicted wrong
    values before the manifest was covered by the digest; now each raises, naming the digest."""
    kind = kinds[name]
    doc = semantic_edit(_manifest(kind.blob), edit)
    assert doc is not None
    path = tmp_path / "edited"
    path.write_bytes(_rezip(kind.blob, doc))
    with pytest.raises(DatasetIntegrityError, match="does not match its manifest_sha256"):
        kind.load(path)


@pytest.mark.parametrize(("name", "edit"), [(n, e) for e in SEMANTIC_EDITS for n in sorted(CAUGHT_WITHOUT_DIGEST.get(e, ()))])
def test_a_version_1_file_is_checked_for_consistency(name: str, edit: str, kinds: dict[str, Kind],
                                                     tmp_path: Path) -> None:
    """Without a digest (files written before it), the edits the arrays contradict still raise;
    the others (a rename, a policy, a value head's bounds) only the digest sees, as
    affordance/archive.py says."""
    kind = kinds[name]
    doc = semantic_edit(_as_version_1(_manifest(kind.blob)), edit)
    assert doc is not None
    assert check_damaged(kind, _rezip(kind.blob, doc), tmp_path) == "error"


@pytest.mark.parametrize("name", KIND_NAMES)
def test_a_version_1_file_loads_with_a_warning(name: str, kinds: dict[str, Kind], tmp_path: Path) -> None:
    """Files users already have (archive version 1) load as saved, with a LegacyArchiveWarning
    naming the file; saving them again writes version 2."""
    kind = kinds[name]
    path = tmp_path / "old"
    path.write_bytes(_rezip(kind.blob, _as_version_1(_manifest(kind.blob))))
    with pytest.warns(LegacyArchiveWarning, match=r"old'? was written by an earlier version"):
        back = kind.load(path)
    assert kind.same(back)
    resaved = back.save(tmp_path / "new")
    assert _manifest(resaved.read_bytes())["archive_version"] == 2


def test_the_digest_ignores_formatting(kinds: dict[str, Kind], tmp_path: Path) -> None:
    """Re-indenting the manifest (another JSON writer, a pretty-printer) keeps it valid: the
    digest is of the values. Changing a number's spelling to another value does not."""
    kind = kinds["mlp"]
    with zipfile.ZipFile(io.BytesIO(kind.blob)) as zf:
        entries = {i.filename: zf.read(i) for i in zf.infolist()}
    doc = json.loads(entries["manifest.json"])
    for text, outcome in ((json.dumps(doc, indent=7), "same"),
                          (json.dumps(doc, separators=(",", ":")), "same"),
                          (json.dumps(_set(doc, ("params", "learning_rate"), 0.0010000001)), "error")):
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w") as zw:
            for k, v in entries.items():
                zw.writestr(k, text.encode() if k == "manifest.json" else v)
        assert check_damaged(kind, out.getvalue(), tmp_path) == outcome


# ---------------------------------------------------------------------------- files users already have

V1 = Path(__file__).resolve().parent / "data" / "archive-v1"


@pytest.mark.parametrize("name", ["mlp", "conv", "gb", "ens"])
def test_predictors_written_before_the_digest_load_and_predict_as_then(name: str) -> None:
    """Files written by commit d1398e0 (archive version 1, data/archive-v1/make_v1_archives.py)
    load with a LegacyArchiveWarning and predict what that code predicted: bit for bit on the numpy
    they were made with, to the last bit or two on another (numpy 1.26 rounds one of 80 entries
    a unit in the last place differently: CI's floors step)."""
    from affordance import load_predictor

    X_old = np.load(V1 / "X.npy")
    with pytest.warns(LegacyArchiveWarning, match=r"archive version 1, no manifest digest"):
        pred = load_predictor(V1 / f"{name}.npz")
    with np.load(V1 / "predictions.npz") as expected:
        np.testing.assert_array_max_ulp(pred.predict(X_old), expected[name], maxulp=4)


def test_a_dataset_written_before_the_digest_loads() -> None:
    with pytest.warns(LegacyArchiveWarning):
        ds = AffordanceDataset.load(V1 / "ds.npz")
    assert len(ds) == 40 and ds.measurement_names == ["success", "ngom"] and ds.metadata == {"policy": "SLM"}
    np.testing.assert_array_equal(ds.X, np.load(V1 / "X.npy"))


# ---------------------------------------------------------------------------- other packages' archives


def _same_type_variant(value: Any) -> Any:
    """Another value of the same JSON type (what a careful hand edit writes)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        return value + 1
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, list):
        return [*value, value[0]] if value else [0]
    return {**value, "extra": 1}


def test_a_domain_archive_refuses_every_edit(tmp_path: Path) -> None:
    """A domain's own format through affordance.archive (the hook domain's DQN policies and
    checkpoints): every node changed to another value of its type, and every key removed,
    raises DatasetIntegrityError; reserved keys cannot be written."""
    from affordance.archive import read_archive, write_archive

    manifest = {"format": "my-format", "format_version": 1, "agent": "CM", "steps": 200, "lr": 5e-4,
                "shape": {"hidden": [64, 64], "dueling": False}}
    blob = write_archive(tmp_path / "policy.npz", manifest, {"q.w": np.arange(6.0).reshape(2, 3)}).read_bytes()
    doc = _manifest(blob)
    edits = [_set(doc, path, _same_type_variant(v)) for path, v in _nodes(doc)]
    edits += [_delete(doc, path) for path, _ in _nodes(doc) if isinstance(path[-1], str)]
    assert len(edits) > 20
    target = tmp_path / "edited.npz"
    for edited in edits:
        target.write_bytes(_rezip(blob, edited))
        with pytest.raises(DatasetIntegrityError):
            read_archive(target, expected_format="my-format", supported_versions=(1,))
    target.write_bytes(_rezip(blob, doc))  # the same manifest, rewritten: still valid
    back, arrays = read_archive(target, expected_format="my-format", supported_versions=(1,))
    assert {k: v for k, v in back.items() if k != "arrays"} == manifest
    np.testing.assert_array_equal(arrays["q.w"], np.arange(6.0).reshape(2, 3))
    for key in ("arrays", "archive_version", "manifest_sha256"):
        with pytest.raises(InvalidInputError, match="reserved"):
            write_archive(tmp_path / "x.npz", {**manifest, key: 1}, {})


def test_is_archive_of_names_the_format_and_is_false_for_anything_else(tmp_path):
    from affordance.archive import archive_format, is_archive_of, write_archive

    path = tmp_path / "a.npz"
    write_archive(path, {"format": "gam-test-format"}, {"x": np.arange(3)})
    assert archive_format(path) == "gam-test-format"
    assert is_archive_of(path, "gam-test-format") and not is_archive_of(path, "gam-other")
    assert not is_archive_of(tmp_path / "missing.npz", "gam-test-format")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert not is_archive_of(tmp_path / "junk.npz", "gam-test-format")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[:40])
    assert not is_archive_of(truncated, "gam-test-format")
