"""README.md and docs/*.md: every relative link and image points at a file that exists, and the
README stays a front page (at most 25,000 bytes). No network: web and mail links are skipped."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_BYTES = 25_000

FENCED = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)  # fenced code blocks
INLINE_CODE = re.compile(r"(`+).+?\1", re.S)
# [text](target) and ![alt](target), target optionally in <...> and followed by a "title"
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*(<[^>]*>|[^\s)]+)(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
REFERENCE_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)", re.M)  # [label]: target
HTML_ATTR = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)\s*=\s*[\"']([^\"']+)[\"']", re.I)
EXTERNAL = re.compile(r"^(?:[a-z][a-z0-9+.-]*:|//)", re.I)  # http:, https:, mailto:, ...


def link_targets(text: str) -> list[str]:
    """The link and image targets of a markdown text, outside code."""
    text = FENCED.sub("", text)
    text = INLINE_CODE.sub("", text)
    found = [m.group(1) for m in INLINE_LINK.finditer(text)]
    found += [m.group(1) for m in REFERENCE_DEF.finditer(text)]
    found += [m.group(1) for m in HTML_ATTR.finditer(text)]
    return [t[1:-1] if t.startswith("<") and t.endswith(">") else t for t in found]


def missing_targets(page: Path) -> list[str]:
    """The relative targets of `page` whose file does not exist (anchors stripped)."""
    missing = []
    for target in link_targets(page.read_text(encoding="utf-8")):
        if EXTERNAL.match(target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0].split("?", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    return missing


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page):
    assert missing_targets(page) == [], f"{page.relative_to(ROOT)} links to files that do not exist"


def test_readme_is_a_front_page():
    size = README.stat().st_size
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; keep it at most {README_MAX_BYTES} (details go in docs/)"


def test_the_parser_finds_what_it_should(tmp_path):
    (tmp_path / "there.md").write_text("x")
    (tmp_path / "pic.png").write_bytes(b"")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md) [anchor](there.md#a-section) ![img](pic.png \"title\") [self](#top)\n"
        "[web](https://example.org/x.md) [mail](mailto:a@b.c) `[code](gone_inline.md)`\n"
        "```\n[fenced](gone_fenced.md)\n```\n"
        "[gone](gone.md) ![gone image](gone.png) [gone too](<gone too.md#x>)\n"
        "[ref]: gone_ref.md\n"
    )
    assert missing_targets(page) == ["gone.md", "gone.png", "gone too.md#x", "gone_ref.md"]
