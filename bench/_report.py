"""Shared by the benchmarks: print a table and write it into a section of a docs page."""

from __future__ import annotations

import re
from pathlib import Path

DOCS = Path(__file__).resolve().parent.parent / "docs"


def markdown_table(header: list[str], rows: list[list[object]]) -> str:
    """A GitHub markdown table; floats keep what the caller formatted."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_section(page: str, section: str, markdown: str) -> Path:
    """Replace (or append) the block of ``section`` in ``docs/<page>``.

    Each benchmark owns one block between ``<!-- begin NAME -->`` and
    ``<!-- end NAME -->`` markers, so several benchmarks can share a page.
    """
    path = DOCS / page
    text = path.read_text(encoding="utf-8") if path.exists() else f"# {path.stem.title()}\n"
    block = f"<!-- begin {section} -->\n{markdown.strip()}\n<!-- end {section} -->"
    pattern = re.compile(
        rf"<!-- begin {re.escape(section)} -->.*?<!-- end {re.escape(section)} -->", re.S
    )
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else (
        text.rstrip("\n") + "\n\n" + block + "\n"
    )
    path.write_text(text, encoding="utf-8")
    return path


def best_of(n: int, fn) -> float:
    """The shortest of ``n`` wall-clock timings of ``fn()``, seconds."""
    import time

    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)
