"""Test-wide settings.

Under CI (``CI`` set, as ``.ci/run`` is run) hypothesis draws its examples deterministically
and keeps no example database, so a green run on a commit stays green; locally it explores
freely and remembers failures in ``.hypothesis/``.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
