"""The core's pickle-free, checksummed archive, public for other packages' own files.

An archive is a zip of ``.npy`` arrays plus a JSON manifest naming its ``format`` and
``format_version``; writes are atomic (:mod:`affordance.atomic`). Datasets and predictors use
it; a domain uses it for its own files (e.g. the hook domain's DQN checkpoints and policies)
through this module::

    write_archive(path, {"format": "my-format", "format_version": 1, ...}, {"w": array})
    manifest, arrays = read_archive(path, expected_format="my-format", supported_versions=(1,))

What is checked on read (the promise):

- every array's dtype, shape and SHA-256 are recorded in the manifest and verified;
- the manifest itself is covered by ``manifest_sha256``, the SHA-256 of the canonical JSON of
  all its other keys (sorted keys, no whitespace), so any change of a key or a value, a hand
  edit included, raises; re-indenting the JSON or re-zipping the file does not change it;
- the loaders of the library's own formats also verify the manifest's meaning against the
  arrays (measurement names unique and as many as the heads, kinds consistent with the stored
  normalisation, bounds valid, the recorded class the class being loaded).

Any damage (truncation, flipped bytes, junk, a hand-edited manifest) raises
:class:`~affordance.errors.DatasetIntegrityError` naming the file and what failed; a missing
file or another format :class:`~affordance.errors.DatasetError`. The digest guards against
accidents, not attacks: whoever edits a file on purpose can recompute it.

Files of archive version 1 (written before 2026-12-20, with neither ``archive_version`` nor
``manifest_sha256`` in the manifest) still load, with a
:class:`~affordance.errors.LegacyArchiveWarning`: their arrays are verified as above, their
manifest only by the semantic checks, so an edit those cannot see (two measurement names
swapped, a metadata field) goes unnoticed in them. Loading and saving such a file again
writes version 2. ``manifest_sha256`` is reserved, as are ``arrays`` and ``archive_version``.
"""

from __future__ import annotations

from affordance._persist import (
    ARCHIVE_VERSION,
    archive_format,
    is_archive_of,
    manifest_digest,
    read_archive,
    write_archive,
)
from affordance.errors import LegacyArchiveWarning

__all__ = ["ARCHIVE_VERSION", "LegacyArchiveWarning", "archive_format", "is_archive_of", "manifest_digest",
           "read_archive", "write_archive"]
