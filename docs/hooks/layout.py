"""MkDocs hook: the "Package layout" page, generated from the source at build time.

Walks the package folder with `ast` (nothing is imported) and lists every package folder and
module with the summary of its docstring (its first paragraph, on one line), so that the page
follows the code when modules move. Registered in mkdocs.yml under ``hooks:``; the page is
``layout.md`` in the nav.
"""

from __future__ import annotations

import ast
import logging
import re
from pathlib import Path
from typing import TYPE_CHECKING

from mkdocs.structure.files import File, Files

if TYPE_CHECKING:
    from mkdocs.config.defaults import MkDocsConfig
    from mkdocs.livereload import LiveReloadServer

PACKAGE = "vbi_bayes"
PAGE = "layout.md"

# A logger under "mkdocs": its warnings count in a strict build.
log = logging.getLogger("mkdocs.hooks.layout")


def summary(path: Path) -> str:
    """The first paragraph of the module docstring of ``path``, on one line ("" if none)."""
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except (OSError, SyntaxError, ValueError) as exc:
        log.warning("layout: cannot read the docstring of %s: %s", path, exc)
        return ""
    doc = (ast.get_docstring(tree) or "").strip()
    first = " ".join(doc.split("\n\n", 1)[0].split())
    # Outside code spans, a "<" would open raw HTML in Markdown.
    parts = re.split(r"(`+[^`]*`+)", first)
    return "".join(p if p.startswith("`") else p.replace("<", "&lt;") for p in parts)


def package_summary(folder: Path) -> str:
    """The summary of a package folder's ``__init__.py``, or a note that it has none."""
    init = folder / "__init__.py"
    return summary(init) if init.is_file() else "(a folder without `__init__.py`)"


def folders(root: Path) -> list[Path]:
    """Every folder under ``root`` (itself included) that holds a Python module."""
    found = {p.parent for p in root.rglob("*.py") if "__pycache__" not in p.parts}
    return sorted(found, key=lambda p: p.relative_to(root).parts)


def render(root: Path) -> str:
    """The Markdown of the layout page for the package folder ``root``."""
    lines = [
        "# Package layout",
        "",
        f"Every package folder and module of `{root.name}/`, with the first paragraph of its",
        "docstring. This page is generated when the site is built (`docs/hooks/layout.py` reads",
        "the source with `ast`), so it lists the modules that exist.",
    ]
    dirs = folders(root)
    for folder in dirs:
        name = folder.relative_to(root.parent).as_posix()
        lines += ["", f"## `{name}/`", ""]
        lines += [package_summary(folder) or "(no docstring)", ""]
        rows = [(f"{sub.name}/", package_summary(sub)) for sub in dirs if sub.parent == folder]
        rows += [
            (mod.name, summary(mod))
            for mod in sorted(folder.glob("*.py"))
            if mod.name != "__init__.py"
        ]
        lines += [f"- `{path}`: {text or '(no docstring)'}" for path, text in rows]
    return "\n".join(lines) + "\n"


def package_root(config: MkDocsConfig) -> Path:
    return Path(config.config_file_path).resolve().parent / PACKAGE


def on_files(files: Files, config: MkDocsConfig) -> Files:
    root = package_root(config)
    if not root.is_dir():
        log.warning("layout: no package folder %s", root)
        return files
    files.append(File.generated(config, PAGE, content=render(root)))
    return files


def on_serve(server: LiveReloadServer, config: MkDocsConfig, builder) -> LiveReloadServer:
    server.watch(str(package_root(config)))
    return server
