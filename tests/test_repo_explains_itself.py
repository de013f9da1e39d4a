"""The repository explains itself: nothing in it cites a document that is not in it.

Code, tests, benchmarks, configs, example sweeps and the README cite ``docs/`` (or the paper's
equation numbers), never a design note, a numbered list or an issue tracker kept elsewhere.
Two checks:

1. no file contains an outside reference (the patterns of :data:`OUTSIDE`), reported as
   ``file:line``;
2. every ``docs/<file>.md`` cited exists, every ``docs/<file>.md#anchor`` names a heading of
   that file, and every ``docs/<file>.md, "Heading"`` names (the start of) one of its headings.

Markdown links between the pages of ``docs/`` are checked the same way (file and anchor).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
SELF = Path(__file__).resolve()

#: what is scanned: these folders (recursively) and files, relative to the repository root
SCANNED = ("jaxsync", "tests", "benchmarks", "configs", "sweeps", ".ci", "README.md")
#: suffixes of text files that may hold comments, docstrings or user-visible strings
#: ("" = extensionless scripts such as .ci/run)
TEXT_SUFFIXES = {".py", ".yaml", ".yml", ".md", ".c", ".h", ".json", ".txt", ".toml", ".cfg",
                 ".sh", ".ini", ""}

#: outside references: a document, a numbered list or an issue tracker kept elsewhere
OUTSIDE = {
    "THEORY": re.compile(r"\bTHEORY\b"),
    "RELIABILITY": re.compile(r"\bRELIABILITY\b"),
    "DESIGN": re.compile(r"\bDESIGN\b"),
    "pitfall <number>": re.compile(r"\b[Pp]itfalls?\s*#?\d"),
    "issue <number>": re.compile(r"\b[Ii]ssues?\s*#?\d"),
    "../shared": re.compile(r"\.\./shared|/work/shared"),
    "§ (a section sign of an outside document)": re.compile("\u00a7"),
}

#: docs/<file>.md, optionally #anchor or , "Heading" (the heading may wrap onto the next line)
CITATION = re.compile(r'docs/([A-Za-z0-9_./-]+?\.md)(?:#([A-Za-z0-9_-]+)|,\s+"([^"]+)")?')
#: a markdown link target inside docs/: (file.md#anchor), (#anchor) or (file.md)
DOC_LINK = re.compile(r"\]\(([A-Za-z0-9_./-]*?\.md)?(?:#([A-Za-z0-9_-]+))?\)")


def scanned_files() -> list:
    out = []
    for name in SCANNED:
        path = REPO / name
        if path.is_file():
            out.append(path)
            continue
        for p in sorted(path.rglob("*")):
            if (p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts
                    and p.resolve() != SELF):
                out.append(p)
    return out


def _text(path: Path):
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:          # a binary file with a text-like name: nothing to cite
        return None


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces -> '-'."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _norm(text: str) -> str:
    return " ".join(text.replace("`", "").split()).lower()


def headings(doc: Path) -> list:
    """The headings of a markdown file (outside fenced code blocks), as written."""
    out, fenced = [], False
    for line in doc.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,6} ", line):
            out.append(line.lstrip("#").strip())
    return out


def citation_problems(path: Path, text: str, base: Path = DOCS) -> list:
    """Every docs/ citation in ``text`` that does not resolve, as 'file:line: why'."""
    rel = path.relative_to(REPO)
    bad = []
    for m in CITATION.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        doc = base / m.group(1)
        if not doc.is_file():
            bad.append(f"{rel}:{line}: docs/{m.group(1)} does not exist")
            continue
        heads = headings(doc)
        anchor, quoted = m.group(2), m.group(3)
        if anchor and anchor not in {slug(h) for h in heads}:
            bad.append(f"{rel}:{line}: docs/{m.group(1)} has no heading with anchor #{anchor}")
        if quoted and not any(_norm(h).startswith(_norm(quoted)) for h in heads):
            bad.append(f'{rel}:{line}: docs/{m.group(1)} has no heading "{quoted}"')
    return bad


def test_no_outside_references():
    hits = []
    for path in scanned_files():
        text = _text(path)
        if text is None:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for what, pattern in OUTSIDE.items():
                if pattern.search(line):
                    hits.append(f"{path.relative_to(REPO)}:{lineno}: {what}: {line.strip()}")
    assert not hits, (f"{len(hits)} reference(s) to documents outside the repository; cite "
                      "docs/ or the paper's equation numbers instead:\n" + "\n".join(hits))


def test_cited_docs_exist():
    bad = []
    for path in scanned_files():
        text = _text(path)
        if text is not None:
            bad += citation_problems(path, text)
    assert not bad, "citations of docs/ that do not resolve:\n" + "\n".join(bad)


def test_links_between_docs_resolve():
    bad = []
    for page in sorted(DOCS.glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for m in DOC_LINK.finditer(text):
            target = (page.parent / m.group(1)) if m.group(1) else page
            line = text.count("\n", 0, m.start()) + 1
            where = f"{page.relative_to(REPO)}:{line}"
            if not target.is_file():
                bad.append(f"{where}: {m.group(1)} does not exist")
            elif m.group(2) and m.group(2) not in {slug(h) for h in headings(target)}:
                bad.append(f"{where}: {target.name} has no heading with anchor #{m.group(2)}")
    assert not bad, "links inside docs/ that do not resolve:\n" + "\n".join(bad)


@pytest.mark.parametrize("heading, anchor", [
    ("Robot model (1)-(3)", "robot-model-1-3"),
    ("The coupling matrix M_c (12) and Lemma 1", "the-coupling-matrix-m_c-12-and-lemma-1"),
    ("Critical radius: `jaxsync radius`", "critical-radius-jaxsync-radius"),
    ("M_v and Lemma 3: mu1* (43) and mu2* (44)", "m_v-and-lemma-3-mu1-43-and-mu2-44"),
])
def test_slug(heading, anchor):
    assert slug(heading) == anchor


def test_checks_can_fail(tmp_path):
    """The checkers report what they should: an outside reference, a missing page, a wrong
    anchor, a wrong quoted heading."""
    for what, sample in [("THEORY", "see THEORY §4.2"), ("pitfall <number>", "(pitfall 18)"),
                         ("issue <number>", "issue 4"), ("RELIABILITY", "RELIABILITY B7"),
                         ("../shared", "../shared/DESIGN.md")]:
        assert OUTSIDE[what].search(sample), what
    assert not any(p.search("the docs/status.md rule, Section VII, Lemma 2")
                   for p in OUTSIDE.values())
    fake = REPO / "jaxsync" / "x.py"
    text = ('a docs/nope.md b\n docs/equations.md#no-such-anchor\n'
            'docs/equations.md, "No such\n   heading"\ndocs/equations.md, "Observer (19)"\n')
    bad = citation_problems(fake, text)
    assert len(bad) == 3 and bad[0].startswith("jaxsync/x.py:1:"), bad
    assert bad[2].startswith("jaxsync/x.py:3:"), bad


def stale_slow_entries(lines, repo=REPO) -> list:
    """Entries of tests/slow_tests.txt that no longer name a test: a missing file, or no
    ``def <name>(`` in it (a renamed or deleted test would silently re-enter the fast subset
    under its new name, or the list would keep dead lines)."""
    bad = []
    for ln in lines:
        path, _, rest = ln.partition("::")
        name = rest.split("[", 1)[0]
        f = repo / path
        if not (f.is_file() and name and re.search(rf"^\s*def {re.escape(name)}\(", f.read_text(),
                                                    re.M)):
            bad.append(ln)
    return bad


def test_slow_list_names_existing_tests():
    from conftest import slow_tests
    entries = sorted(slow_tests())
    assert len(entries) > 50, entries
    assert not stale_slow_entries(entries)
    assert stale_slow_entries(["tests/test_nope.py::test_x", "tests/conftest.py::test_gone[a]"]) \
        == ["tests/test_nope.py::test_x", "tests/conftest.py::test_gone[a]"]
