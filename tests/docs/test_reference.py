"""The project cites its facts from docs/reference.md, by section name, and nothing else."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "docs" / "reference.md"


def _sources() -> list[Path]:
    return [p for top in ("affordance", "domains", "tests", "docs") for p in (ROOT / top).rglob("*")
            if p.suffix in (".py", ".md") and p != Path(__file__).resolve()] + [ROOT / "README.md"]


def test_no_citation_of_a_file_users_do_not_have() -> None:
    offenders = [str(p.relative_to(ROOT)) for p in _sources() if "REFERENCE.md" in p.read_text()]
    assert offenders == []


def test_cited_sections_exist() -> None:
    headings = set(re.findall(r"^## (.+)$", REFERENCE.read_text(), flags=re.M))
    cited: set[str] = set()
    cite = re.compile(r"reference\.md\)?,((?:\s*(?:and\s+)?\*[^*]+\*)+)")
    for path in _sources():
        text = " ".join(path.read_text().replace("#", " ").split())  # docstrings wrap lines
        for group in cite.findall(text):
            cited.update(s.strip() for s in re.findall(r"\*([^*]+)\*", group))
    assert cited, "no citation found: the pattern is wrong"
    assert sorted(cited - headings) == []
