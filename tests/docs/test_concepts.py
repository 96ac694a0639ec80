"""docs/concepts.md, section "Writing your own intent": its code blocks run in order, and each
``print(...)  # expected`` line prints exactly what its comment says."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

CONCEPTS = Path(__file__).resolve().parents[2] / "docs" / "concepts.md"
SECTION = "## Writing your own intent"


def _section_blocks() -> list[str]:
    text = CONCEPTS.read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    return re.findall(r"```python\n(.*?)```", text[start : end if end >= 0 else None], flags=re.S)


def test_custom_intent_section_runs_and_prints_what_it_says() -> None:
    blocks = _section_blocks()
    assert len(blocks) == 3
    code = "\n".join(blocks)
    expected = [m.group(1).strip() for m in re.finditer(r"^print\(.*\)  # (.*)$", code, flags=re.M)]
    assert len(expected) == 8
    out = io.StringIO()
    ns: dict[str, object] = {"__name__": "concepts_custom_intents"}
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(CONCEPTS), "exec"), ns)
    printed = [line.strip() for line in out.getvalue().splitlines()]
    assert printed == expected
    # the numbers the prints show are the intents' definitions, checked independently here
    X = np.asarray(ns["X"])
    assert np.array_equal((X[:, 2] <= 10.0) & (X[:, 1] <= 0.05), [False, False, True, True])  # steps, drop
    assert np.allclose(np.maximum(50.0 * X[:, 1] + X[:, 2] - 16.0, 0.0), [0.0, 3.0, 0.0, 0.0])
