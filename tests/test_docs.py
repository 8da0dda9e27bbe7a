"""The documentation the code cites is in the repository, and the pages hold no dead links or machine-local paths.

Code cites sections as ``docs/math.md §4`` (or ``docs/math.md §3, §4``); each such citation must name an existing
page with a numbered heading of that number (``## 4. ...``, ``### 6.1 ...``).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CODE_DIRS = ("balero", "tests", "benchmarks", "models")
SECTION = r"§\s*(\d+(?:\.\d+)*)"
CITATION = re.compile(r"(docs/[A-Za-z0-9_./-]+\.md)`*\s*" + SECTION + r"((?:\s*(?:,|and|or)\s*§\s*\d+(?:\.\d+)*)*)")
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
# Spelled in two pieces so that this file does not match itself.
STALE = (re.compile(r"(?<!docs/)MATH" r"\.md"), re.compile(r"shared/" r"notes"))


def _code_files():
    for folder in CODE_DIRS:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix in (".py", ".ipynb") and ".ipynb_checkpoints" not in path.parts:
                yield path


def _pages():
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _sections(page: Path) -> set[str]:
    return set(HEADING.findall(page.read_text(encoding="utf-8")))


def _citations(text: str):
    for match in CITATION.finditer(text):
        page, first, rest = match.groups()
        yield match, page, [first, *re.findall(SECTION, rest)]


def test_the_citation_pattern_reads_the_forms_the_code_uses():
    text = "see docs/math.md §3, §4 and §6.1; ``docs/physics.md`` §2; docs/math.md §4 (c)"
    found = [(page, numbers) for _, page, numbers in _citations(text)]
    assert found == [("docs/math.md", ["3", "4", "6.1"]), ("docs/physics.md", ["2"]), ("docs/math.md", ["4"])]


def test_every_cited_section_exists():
    sections, missing, n = {}, [], 0
    for path in _code_files():
        text = path.read_text(encoding="utf-8")
        for match, page, numbers in _citations(text):
            target = ROOT / page
            if page not in sections:
                sections[page] = _sections(target) if target.is_file() else None
            line = text.count("\n", 0, match.start()) + 1
            for number in numbers:
                n += 1
                if sections[page] is None:
                    missing.append(f"{path.relative_to(ROOT)}:{line}: {page} does not exist")
                elif number not in sections[page]:
                    missing.append(f"{path.relative_to(ROOT)}:{line}: {page} has no section {number}")
    assert n > 0, "no docs/... § citations found: the pattern or the folders are wrong"
    assert not missing, "\n".join(missing)


def test_code_cites_no_document_outside_the_repository():
    here = Path(__file__).resolve()
    stale = []
    for path in _code_files():
        if path.resolve() == here:
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if any(p.search(line) for p in STALE):
                stale.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not stale, "cite docs/... pages of this repository instead:\n" + "\n".join(stale)


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_pages_hold_no_machine_local_paths(page):
    bad = [f"{n}: {line.strip()}" for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
           if "/tmp/" in line]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_to_existing_files(page):
    dead = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor in the same page
        path = (page.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            dead.append(target)
    assert not dead, f"dead links in {page.relative_to(ROOT)}: {dead}"


def test_the_readme_links_every_docs_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    linked = {(ROOT / t.split("#", 1)[0]).resolve() for t in LINK.findall(readme)}
    unlinked = [p.name for p in sorted((ROOT / "docs").glob("*.md")) if p.resolve() not in linked]
    assert not unlinked, f"README.md does not link {unlinked}"
