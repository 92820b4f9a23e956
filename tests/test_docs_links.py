"""Every relative link and image of README.md and docs/*.md resolves, and the README stays short.

A link or image whose target is a relative path must name a file or folder of the checkout
(resolved from the linking file's folder, as GitHub does); a ``#anchor`` must be the slug of a
heading of the target Markdown file (or of the same file for ``#anchor`` alone). Slugs follow
GitHub's documented rule ("Section links" in GitHub's *Basic writing and formatting syntax*):
markup removed leaving its text, lower case, spaces to hyphens, every other punctuation and
whitespace character removed, a repeated slug gets ``-1``, ``-2``, ... GitHub's own example,
``This'll be a _Helpful_ Section About the Greek Letter Θ!`` ->
``thisll-be-a-helpful-section-about-the-greek-letter-θ``, is the reference for the slug function.
Links inside fenced code blocks and inline code are not links and are not checked.

Planted failures (each made this module fail on the real files, then was reverted): a broken
image ``![x](docs/no_such.png)`` and a link ``docs/render.md#no-such-heading`` (a heading that does
not exist) appended to README.md (both reported with ``README.md:172``), README.md padded to 301
lines, and the README's link to docs/python_api.md made plain text (page not reachable). During
the move itself it caught a real error: a link to render.md's "Label dims" heading with a wrong
slug. ``test_checker_finds_planted_faults`` keeps a missing image, page and heading planted for
good, in a temporary folder.
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from urllib.parse import unquote

from tests.conftest import REPO

MAX_README_LINES = 300

_FENCE = re.compile(r"^\s{0,3}(`{3,}|~{3,})")
_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
_CODE_SPAN = re.compile(r"(`+)(.+?)\1")
# [text](target "title") and ![alt](target); the text may hold one level of brackets.
_INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$")
_HTML_SRC = re.compile(r"<(?:img|a)\b[^>]*?\b(?:src|href)=\"([^\"]+)\"", re.IGNORECASE)
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:|^//")


def _prose_lines(text: str):
    """(line number, line) of the lines outside fenced code blocks."""
    fence = None
    for no, line in enumerate(text.splitlines(), 1):
        m = _FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)[0] * len(m.group(1))
            continue
        if fence is not None:
            if m and m.group(1).startswith(fence):
                fence = None
            continue
        yield no, line


def heading_text(raw: str) -> str:
    """A heading's rendered text: code spans keep their content, links their text, emphasis goes."""
    parts = []
    pos = 0
    for m in _CODE_SPAN.finditer(raw):
        parts.append(("md", raw[pos : m.start()]))
        parts.append(("code", m.group(2)))
        pos = m.end()
    parts.append(("md", raw[pos:]))
    out = []
    for kind, s in parts:
        if kind == "md":
            s = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", s)
            s = re.sub(r"<[^>]+>", "", s)
            s = s.replace("**", "").replace("__", "").replace("*", "")
            s = re.sub(r"(?<![0-9A-Za-z])_([^_]+)_(?![0-9A-Za-z])", r"\1", s)
        out.append(s)
    return "".join(out)


def github_slug(text: str) -> str:
    """GitHub's anchor for a heading whose rendered text is ``text`` (before de-duplication)."""
    keep = []
    for ch in text.strip().lower():
        cat = unicodedata.category(ch)
        if ch in " -_" or cat[0] in "LMN":
            keep.append("-" if ch == " " else ch)
    return "".join(keep)


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, line in _prose_lines(path.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if not m:
            continue
        slug = github_slug(heading_text(m.group(2)))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(path: Path):
    """(line number, target) of every link, image and reference definition outside code."""
    for no, line in _prose_lines(path.read_text(encoding="utf-8")):
        m = _REF_DEF.match(line)
        if m:
            yield no, m.group(1)
            continue
        bare = _CODE_SPAN.sub("", line)
        for m in _INLINE_LINK.finditer(bare):
            yield no, m.group(1)
        for m in _HTML_SRC.finditer(bare):
            yield no, m.group(1)


def broken_links(path: Path, root: Path) -> list[str]:
    """One message per relative link of ``path`` that does not resolve inside ``root``."""
    bad = []
    anchor_cache: dict[Path, set[str]] = {}
    for no, target in links(path):
        where = f"{path.relative_to(root)}:{no}: {target!r}"
        if not target:
            bad.append(f"{where}: empty link target")
            continue
        if _SCHEME.match(target):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / unquote(file_part)).resolve() if file_part else path.resolve()
        try:
            dest.relative_to(root.resolve())
        except ValueError:
            bad.append(f"{where}: points outside the repository")
            continue
        if not dest.exists():
            bad.append(f"{where}: no such file {dest.relative_to(root.resolve())}")
            continue
        if anchor and dest.suffix.lower() == ".md":
            if dest not in anchor_cache:
                anchor_cache[dest] = anchors(dest)
            if unquote(anchor).lower() not in anchor_cache[dest]:
                bad.append(f"{where}: no heading with anchor #{anchor} in {dest.relative_to(root.resolve())}")
    return bad


def _doc_files(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


# ---- the reference: GitHub's documented example, and the README's own headings ---------------


def test_slug_matches_githubs_documented_example():
    text = heading_text("This'll be a _Helpful_ Section About the Greek Letter Θ!")
    assert github_slug(text) == "thisll-be-a-helpful-section-about-the-greek-letter-θ"
    assert github_slug(heading_text("Shape space: `augkit shape-space`")) == "shape-space-augkit-shape-space"
    assert github_slug(heading_text("`mask_2` (instance masks)")) == "mask_2-instance-masks"
    assert github_slug(heading_text("Plausible placement ([docs/placement.md](docs/placement.md))")) == (
        "plausible-placement-docsplacementmd"
    )


def test_repeated_headings_get_numbered_anchors(tmp_path):
    (tmp_path / "a.md").write_text("# Figures\n\n## Figures\n\n```\n# Figures\n```\n## Figures\n")
    assert anchors(tmp_path / "a.md") == {"figures", "figures-1", "figures-2"}


# ---- the checks -------------------------------------------------------------------------------


def test_every_relative_link_and_image_resolves():
    bad = [msg for f in _doc_files(REPO) for msg in broken_links(f, REPO)]
    assert not bad, "broken links:\n" + "\n".join(bad)


def test_readme_is_short_and_keeps_the_two_commands():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    n = len(text.splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}): move detail to docs/"
    assert re.search(r"^make demo\b", text, re.MULTILINE) and re.search(r"^make test\b", text, re.MULTILINE)


def test_every_docs_page_is_reachable_from_the_readme():
    """Every docs/*.md page and every picture in docs/ is linked from README.md or a docs page it links."""
    reached: set[Path] = set()
    todo = [REPO / "README.md"]
    while todo:
        f = todo.pop()
        if f in reached:
            continue
        reached.add(f)
        for _, target in links(f):
            if _SCHEME.match(target) or not target.split("#")[0]:
                continue
            dest = (f.parent / unquote(target.split("#")[0])).resolve()
            if dest.suffix.lower() == ".md" and dest.is_file():
                todo.append(dest)
            elif dest.is_file():
                reached.add(dest)
    docs = REPO.resolve() / "docs"
    missing = [p.name for p in sorted(docs.iterdir()) if p.suffix.lower() in (".md", ".png") and p not in reached]
    assert not missing, f"not reachable from README.md: {missing}"


def test_checker_finds_planted_faults(tmp_path):
    """Planted: a missing image, a missing page, a missing heading; a link inside code is ignored."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "page.md").write_text("# Page\n\n## The render stage\n\n![p](pic.png)\n")
    (tmp_path / "docs" / "pic.png").write_bytes(b"\x89PNG")
    (tmp_path / "README.md").write_text(
        "# T\n\n[ok](docs/page.md#the-render-stage) [ok](#t) ![ok](docs/pic.png)\n"
        "![bad](docs/no_such.png)\n[bad](docs/page.md#no-such-heading)\n[bad](docs/gone.md)\n"
        "`[not a link](nowhere.md)`\n\n```\n[not a link](nowhere.md)\n```\n"
    )
    bad = broken_links(tmp_path / "README.md", tmp_path)
    assert [m.split(":")[1] for m in bad] == ["4", "5", "6"], bad
    assert not broken_links(tmp_path / "docs" / "page.md", tmp_path)
