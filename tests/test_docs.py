"""The documentation is self-contained: every relative link and image in README.md and docs/*.md
resolves to a file inside the repository, every #anchor matches a heading of its target (GitHub's
slug rules), no doc cites the paper's text or errata files, which are not in the repository, and
every ``tests/...py::name`` a doc names exists."""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
MATH = re.compile(r"\$\$.+?\$\$|\$[^$\n]+\$")
# [text](target "title") and ![alt](target); the text may hold one level of brackets
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*(<[^>]*>|[^\s()]+(?:\([^\s()]*\)[^\s()]*)*)")
REF_DEFINITION = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(\S+)")
HTML_LINK = re.compile(r"""<(?:a|img)\b[^>]*?\b(?:href|src)\s*=\s*["']([^"']+)["']""", re.I)
HTML_ANCHOR = re.compile(r"""<a\b[^>]*?\b(?:id|name)\s*=\s*["']([^"']+)["']""", re.I)
ATX_HEADING = re.compile(r"^ {0,3}#{1,6}(?:[ \t]+(.*?))?(?:[ \t]+#+)?[ \t]*$")
SETEXT_UNDERLINE = re.compile(r"^ {0,3}(?:=+|-+)[ \t]*$")
EXTERNAL = re.compile(r"^(?:https?:|mailto:)", re.I)
SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)
# Files that are not in this repository: the paper's text and the list of its corrections.
OUT_OF_REPO = [
    (re.compile(r"\bpaper\.md\b", re.I), "paper.md"),
    (re.compile(r"\bERRATA\.md\b"), "ERRATA.md"),
    (re.compile(r"\bERRATA\b"), 'ERRATA (cite docs/errata.md, e.g. "[errata §1](errata.md#...)")'),
]
#: Markdown files the software writes (outputs named in the docs, not citations).
WRITTEN = {"report.md"}
MD_FILE_NAME = re.compile(r"(?<![\w./-])([\w./-]*\w\.md)\b")
URL = re.compile(r"\bhttps?://\S+")
TEST_REFERENCE = re.compile(r"\b(tests/[\w/]+\.py)::(\w+)")


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    lines, fence = [], None
    for number, line in enumerate(text.splitlines(), 1):
        m = FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)
        elif fence is not None:
            closing = line.strip()
            if closing and set(closing) == {fence[0]} and len(closing) >= len(fence):
                fence = None
        else:
            lines.append((number, line))
    return lines


def strip_code_and_math(line: str) -> str:
    return MATH.sub(" ", CODE_SPAN.sub(" ", line))


def slug(heading: str) -> str:
    """GitHub's heading anchor: the heading's text, lower-cased, without punctuation other than
    hyphens and spaces (letters, digits, marks and underscores stay), spaces turned to hyphens."""
    text = re.sub(r"!?\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\([^)]*\)", r"\1", heading)  # links -> their text
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").strip().lower()
    kept = (
        c for c in text if c in " -" or unicodedata.category(c)[0] in "LMN" or unicodedata.category(c) == "Pc"
    )
    return "".join(kept).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every anchor GitHub makes for ``path``: heading slugs (repeats get -1, -2, ...) and
    explicit <a id=...> / <a name=...>."""
    found, seen = set(), {}
    previous = ""
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        text = None
        if m := ATX_HEADING.match(line):
            text = m.group(1) or ""
        elif SETEXT_UNDERLINE.match(line) and previous.strip() and not ATX_HEADING.match(previous):
            text = previous.strip()
        if text is not None:
            base = slug(text)
            count = seen.get(base, 0)
            seen[base] = count + 1
            found.add(base if count == 0 else f"{base}-{count}")
        found.update(HTML_ANCHOR.findall(line))
        previous = line
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every inline link, image, reference definition and HTML link or
    image, outside code and math."""
    out = []
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        html = HTML_LINK.findall(line)
        line = strip_code_and_math(line)
        targets = [t.strip("<>") for t in INLINE_LINK.findall(line)] + REF_DEFINITION.findall(line)
        out.extend((number, t) for t in targets + html)
    return out


def resolve(doc: Path, target: str, root: Path = ROOT) -> tuple[Path | None, str | None, str | None]:
    """(file, anchor, problem) of a relative link ``target`` written in ``doc``, in the
    repository at ``root``; a link starting with / is relative to ``root``, as on GitHub."""
    if SCHEME.match(target):
        return None, None, f"{target}: not a relative link"
    path, _, anchor = target.partition("#")
    path = unquote(path)
    if not path:
        file = doc
    elif path.startswith("/"):
        file = (root / path.lstrip("/")).resolve()
    else:
        file = (doc.parent / path).resolve()
    if not file.is_relative_to(root):
        return None, None, f"{target}: outside the repository"
    if not file.exists():
        return None, None, f"{target}: no such file {file.relative_to(root)}"
    return file, (unquote(anchor) if anchor else None), None


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_the_docs_are_found():
    names = {rel(d) for d in DOCS}
    assert {"README.md", "docs/derivation.md", "docs/conventions.md", "docs/errata.md"} <= names


@pytest.mark.parametrize("doc", DOCS, ids=rel)
def test_relative_links_resolve_inside_the_repository(doc):
    problems = []
    for number, target in links(doc):
        if EXTERNAL.match(target):
            continue
        _, _, problem = resolve(doc, target)
        if problem:
            problems.append(f"{rel(doc)}:{number}: {problem}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("doc", DOCS, ids=rel)
def test_anchors_match_a_heading_of_the_target(doc):
    problems = []
    for number, target in links(doc):
        if EXTERNAL.match(target):
            continue
        file, anchor, problem = resolve(doc, target)
        if problem or anchor is None:
            continue  # unresolved files are the other test's failure
        if file.suffix != ".md":
            problems.append(f"{rel(doc)}:{number}: {target}: an anchor into a non-Markdown file")
        elif anchor not in anchors(file):
            problems.append(
                f"{rel(doc)}:{number}: {target}: no heading of {rel(file)} has the slug {anchor!r}"
            )
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("doc", DOCS, ids=rel)
def test_no_doc_cites_files_outside_the_repository(doc):
    problems = []
    for number, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        named = [what for pattern, what in OUT_OF_REPO if pattern.search(line)]
        problems.extend(f"{rel(doc)}:{number}: names {what}: {line.strip()}" for what in named)
        for name in MD_FILE_NAME.findall(URL.sub(" ", line)):
            if Path(name).name in named or name in WRITTEN:
                continue  # reported above, or an output the software writes
            candidates = [doc.parent / name, ROOT / name]
            if not any(c.is_file() and c.resolve().is_relative_to(ROOT) for c in candidates):
                problems.append(f"{rel(doc)}:{number}: names {name}, which is not in the repository")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("doc", DOCS, ids=rel)
def test_named_tests_exist(doc):
    problems = []
    for number, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        for file, name in TEST_REFERENCE.findall(line):
            path = ROOT / file
            if not path.is_file():
                problems.append(f"{rel(doc)}:{number}: {file} does not exist")
            elif not re.search(rf"^\s*def {name}\(", path.read_text(encoding="utf-8"), re.M):
                problems.append(f"{rel(doc)}:{number}: {file} defines no {name}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("heading", "expected"),
    [
        ("Why dV/dt = −W", "why-dvdt--w"),
        ("Update laws (25), (26) and the projection (27)", "update-laws-25-26-and-the-projection-27"),
        (
            "V (29) and W (30), as computed by `simulation.lyapunov`",
            "v-29-and-w-30-as-computed-by-simulationlyapunov",
        ),
        ("The error s_p: (11)-(15); (16)-(18)", "the-error-s_p-11-15-16-18"),
        ("15. Section IV: Fig. 8, not Fig. 9", "15-section-iv-fig-8-not-fig-9"),
        ("See [conventions](conventions.md)", "see-conventions"),
    ],
)
def test_slug_follows_github(heading, expected):
    assert slug(heading) == expected


def link_problem(root: Path, doc: Path, target: str) -> str | None:
    """What the two link tests report for ``target`` in ``doc`` (repository at ``root``)."""
    file, anchor, problem = resolve(doc, target, root)
    if problem is None and anchor is not None and anchor not in anchors(file):
        problem = f"{target}: unknown anchor"
    return problem


def test_the_checks_catch_a_broken_link_and_an_unknown_anchor(tmp_path):
    """The checks fail where they should: a missing file or image, an unknown anchor in another
    doc and in the same doc, a file outside the repository, and a citation of paper.md; links
    in code blocks are not links."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A\n\n## Known (1)\n", encoding="utf-8")
    doc = tmp_path / "docs" / "b.md"
    doc.write_text(
        "# B\n\n[ok](a.md#known-1) [self](#b) [gone](missing.md) [bad](a.md#unknown) [here](#nowhere)\n"
        "[up](../../outside.md) ![img](figures/none.png) `[code](x.md)` see paper.md\n"
        "```\n[in code](not-checked.md)\n```\n",
        encoding="utf-8",
    )
    found = [t for _, t in links(doc)]
    assert found == [
        "a.md#known-1", "#b", "missing.md", "a.md#unknown", "#nowhere",
        "../../outside.md", "figures/none.png",
    ]  # fmt: skip
    problems = {t: link_problem(tmp_path, doc, t) for t in found}
    assert problems["a.md#known-1"] is None
    assert problems["#b"] is None
    assert "no such file" in problems["missing.md"]
    assert "no such file" in problems["figures/none.png"]
    assert "outside the repository" in problems["../../outside.md"]
    assert "unknown anchor" in problems["a.md#unknown"]
    assert "unknown anchor" in problems["#nowhere"]
    assert any(pattern.search(doc.read_text(encoding="utf-8")) for pattern, _ in OUT_OF_REPO)
