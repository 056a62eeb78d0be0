"""The README's in-page links lead to a heading (GitHub's anchor rules)."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def github_anchors(markdown: str) -> set[str]:
    """Every heading's anchor as GitHub writes it: lower case, punctuation dropped except '-' and
    '_', spaces to '-', and the n-th repeat of an anchor suffixed '-n'. Fenced code is skipped
    (its '# comments' are not headings)."""
    seen: Counter[str] = Counter()
    anchors: set[str] = set()
    in_fence = False
    for line in markdown.splitlines():
        if line.startswith("```"):
            in_fence = not in_fence
            continue
        heading = re.match(r"#{1,6} (.+)", line)
        if in_fence or heading is None:
            continue
        slug = re.sub(r"[^\w\- ]", "", heading.group(1).strip().lower()).replace(" ", "-")
        anchors.add(slug if seen[slug] == 0 else f"{slug}-{seen[slug]}")
        seen[slug] += 1
    return anchors


def test_anchor_rules_on_known_headings() -> None:
    text = "# A (b), c's\n```\n# not a heading\n```\n## Speed\n### Speed\n"
    assert github_anchors(text) == {"a-b-cs", "speed", "speed-1"}


def test_every_in_page_link_has_its_heading() -> None:
    text = README.read_text()
    links = re.findall(r"\]\(#([^)]+)\)", text)
    assert links, "the README's contents list has no in-page links"
    missing = sorted(set(links) - github_anchors(text))
    assert not missing, f"README links to headings that do not exist: {missing}"
