"""The core's pickle-free, checksummed archive, public for other packages' own files.

An archive is a zip of ``.npy`` arrays plus a JSON manifest naming its ``format`` and
``format_version``; every array's dtype, shape and SHA-256 are recorded and verified on read,
and writes are atomic (:mod:`affordance.atomic`). Datasets and predictors use it; a domain uses
it for its own files (e.g. the hook domain's DQN checkpoints and policies) through this module::

    write_archive(path, {"format": "my-format", "format_version": 1, ...}, {"w": array})
    manifest, arrays = read_archive(path, expected_format="my-format", supported_versions=(1,))

Any damage (truncation, flipped bytes, junk, a hand-edited manifest) raises
:class:`~affordance.errors.DatasetIntegrityError`; a missing file or another format
:class:`~affordance.errors.DatasetError`.
"""

from __future__ import annotations

from affordance._persist import read_archive, write_archive

__all__ = ["read_archive", "write_archive"]
