"""The README's library quick-start is executed here, so it cannot rot."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_exactly_two_setup_commands() -> None:
    section = README.read_text().split("## Set up and go", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert [c.strip() for c in commands] == [
        "pip install torch==2.13.0 -e . && gam run",
        'pip install torch==2.13.0 -e ".[dev]" && python -m pytest',
    ]


def test_readme_quickstart_runs() -> None:
    blocks = _python_blocks()
    assert blocks, "README has no python quick-start block"
    namespace: dict[str, object] = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    mask = namespace["mask"]
    assert mask.dtype == bool and mask.shape == (namespace["X"].shape[0],)  # type: ignore[attr-defined]
