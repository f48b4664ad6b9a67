"""The pages of this repository (README.md and docs/**/*.md) and their generated sections.

A section NAME is everything between `<!-- generated:NAME -->` and `<!-- /generated:NAME -->`, in whichever page
holds it: pages are moved and split as they are written, so no section is tied to a page. `locate` finds each
section's page, `replace_section` puts a new body between its markers and leaves everything else as written.
"""

from __future__ import annotations

import re
from pathlib import Path

START = re.compile(r"<!-- generated:([a-z0-9-]+) -->")


class PageError(ValueError):
    """A section is on no page, on two, or its end marker is missing: the message says which."""


def pages(root: Path) -> list[Path]:
    """README.md and every page under docs/, in a fixed order."""
    root = Path(root)
    return [p for p in [root / "README.md", *sorted((root / "docs").rglob("*.md"))] if p.is_file()]


def locate(root: Path) -> dict[str, Path]:
    """{section name: the page that holds it} of every generated section of the pages under `root`."""
    found: dict[str, Path] = {}
    for page in pages(root):
        for name in START.findall(page.read_text()):
            if name in found:
                where = found[name].relative_to(root), page.relative_to(root)
                raise PageError(f"the section {name} is on two pages ({where[0]}, {where[1]}); keep one")
            found[name] = page
    return found


def replace_section(text: str, name: str, body: str, page: str = "README") -> str:
    start, end = f"<!-- generated:{name} -->", f"<!-- /generated:{name} -->"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise PageError(f"{page} has no section {start} ... {end}")
    return pattern.sub(lambda _: f"{start}\n{body}{end}", text)
