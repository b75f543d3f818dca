"""MkDocs hook: a ``\\|`` inside a code span of a table row is a plain ``|`` on the site.

GitHub needs the pipes inside code spans of a table escaped (``\\|``), or they split the
cell; Python-Markdown's tables already keep a code span whole, and would print the
backslash. So the pages stay readable on GitHub and the site shows ``--format png|svg|pdf``.
"""

from __future__ import annotations

import re

CODE_SPAN = re.compile(r"(`+)(.+?)\1")


def unescape_row(line: str) -> str:
    return CODE_SPAN.sub(lambda m: m.group(1) + m.group(2).replace("\\|", "|") + m.group(1), line)


def on_page_markdown(markdown: str, **kwargs) -> str:
    lines, fence = [], False
    for line in markdown.split("\n"):
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
        if not fence and line.lstrip().startswith("|"):
            line = unescape_row(line)
        lines.append(line)
    return "\n".join(lines)
