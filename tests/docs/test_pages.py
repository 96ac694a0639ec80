"""The split between reference and results: reference pages carry no dated measurements, the
glossary defines the project's terms and names files that exist, and the data-flow page names
every stage and every part of the run folder that the pipeline has."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
REFERENCE_PAGES = ["concepts.md", "hooks.md", "grasping.md", "reference.md", "benchmarks.md"]
_DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def _prose(text: str) -> str:
    """Text without link targets (anchors of results pages carry dates) and without the dates
    of cited sources ("read 2026-12-18": when a source was read, not a measurement)."""
    text = re.sub(r"\]\([^)]*\)", "]", text)
    return re.sub(r"\bread " + _DATE.pattern, "", text)


def test_reference_pages_hold_no_dated_measurement() -> None:
    found = {page: _DATE.findall(_prose((DOCS / page).read_text())) for page in REFERENCE_PAGES}
    assert {p: d for p, d in found.items() if d} == {}


def test_the_date_check_can_fail() -> None:
    assert _DATE.findall(_prose("## A run (measured 2026-12-17)\nread 2026-12-18 [x](a.md#b-2026-12-17)")) == [
        "2026-12-17"]


def test_every_results_page_is_listed_in_the_index() -> None:
    index = (DOCS / "results" / "index.md").read_text()
    pages = sorted(p.name for p in (DOCS / "results").glob("*.md") if p.name != "index.md")
    assert pages and [p for p in pages if f"]({p})" not in index] == []


def test_glossary_defines_the_terms_and_names_real_files() -> None:
    text = (DOCS / "glossary.md").read_text()
    terms = [t.rstrip(".") for t in re.findall(r"^\*\*(.+?)\*\*", text, flags=re.M)]
    for term in ["TAG", "MAP", "MAGF", "SLM", "CM", "HM", "NGOM", "Strategies I-IV", "Measurement",
                 "General intent", "Epsilon", "Baseline policy", "Decision rule", "Guarantee",
                 "Scene, state, group", "`AffordanceDataset`", "`estimate_consequences`", "`IntentFilter`",
                 "`ChunkStore`", "Executor"]:
        assert any(t == term or t.startswith(term + " ") for t in terms), term
    paths = set(re.findall(r"`((?:affordance|domains)/[\w/]+(?:\.py)?)`", text))
    assert len(paths) > 10
    assert sorted(p for p in paths if not (ROOT / p).exists()) == []


def test_data_flow_names_every_stage_and_run_folder_part() -> None:
    from domains.hooks.experiments.config import STAGES
    from domains.hooks.experiments.pipeline import RunFolder
    from domains.hooks.experiments.train_stage import STAGING

    text = (DOCS / "data-flow.md").read_text()
    assert " -> ".join(STAGES) in text
    assert all(f"| {stage} |" in text for stage in STAGES)
    folder = RunFolder(Path("runs") / "x")
    parts = [folder.config, folder.status, folder.tags, folder.labels, folder.maps, folder.evaluation,
             folder.report, folder.agent("CM", 0).parent / STAGING, folder.root / ".lock"]
    missing = [p.relative_to(folder.root).as_posix() for p in parts
               if f"`{p.relative_to(folder.root).as_posix()}" not in text]
    assert missing == []


def test_every_results_page_states_its_provenance() -> None:
    """Each results page names the commit(s) that recorded its figures and their dates."""
    missing = []
    for page in sorted((DOCS / "results").glob("*.md")):
        if page.name == "index.md":
            continue
        text = page.read_text()
        if not (re.search(r"\*Recorded in [^*]*\bcommits? [0-9a-f]{7}", text) and _DATE.search(text)):
            missing.append(page.name)
    assert missing == []
