"""The documentation site builds in strict mode, and the README stays a short front door.

One strict ``mkdocs build`` (the venv's python, into a temporary folder) per module: it must
exit 0 without a warning, produce every page of the nav, render the API reference, and list
every module of the package on the generated layout page. The README's relative links and
images must resolve to files of the repository.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
CONFIG = ROOT / "mkdocs.yml"
PACKAGE = ROOT / "vbi_bayes"


@pytest.fixture(scope="module")
def config() -> dict:
    return yaml.safe_load(CONFIG.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    site = tmp_path_factory.mktemp("site")
    # Material's end-of-life banner is not a build message; keep the output to the build's.
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return site, result


def nav_pages(nav: list) -> list[str]:
    """Every page (a .md path under docs_dir) named in the nav, in order."""
    pages = []
    for entry in nav:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        if isinstance(value, list):
            pages += nav_pages(value)
        elif isinstance(value, str) and not re.match(r"[a-z]+://", value):
            pages.append(value)
    return pages


def built_path(page: str, use_directory_urls: bool) -> str:
    """Where MkDocs writes the page ``page`` (a .md path) in the site."""
    stem = page.removesuffix(".md")
    if not use_directory_urls:
        return stem + ".html"
    if stem == "index" or stem.endswith("/index"):
        return stem + ".html"
    return stem + "/index.html"


def test_strict_build_passes_without_warnings(build):
    _, result = build
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert "WARNING" not in output, output


def test_every_nav_page_is_built(build, config):
    site, result = build
    assert result.returncode == 0, result.stderr
    pages = nav_pages(config["nav"])
    assert "model.md" in pages  # the physics contract keeps its path: code cites it
    use_directory_urls = config.get("use_directory_urls", True)
    missing = [p for p in pages if not (site / built_path(p, use_directory_urls)).is_file()]
    assert not missing, missing


def test_reference_pages_render_their_objects(build, config):
    site, result = build
    assert result.returncode == 0, result.stderr
    docs = ROOT / config.get("docs_dir", "docs")
    use_directory_urls = config.get("use_directory_urls", True)
    targets = 0
    for page in sorted((docs / "reference").rglob("*.md")):
        html = (site / built_path(page.relative_to(docs).as_posix(), use_directory_urls)).read_text(
            encoding="utf-8"
        )
        for name in re.findall(r"^::: *([\w.]+)", page.read_text(encoding="utf-8"), re.M):
            targets += 1
            assert f'id="{name}.' in html, (page, name)  # its members are rendered
    assert targets >= 1


def test_api_reference_shows_the_names_of_all(build, config):
    site, result = build
    assert result.returncode == 0, result.stderr
    use_directory_urls = config.get("use_directory_urls", True)
    html = (site / built_path("reference/api.md", use_directory_urls)).read_text(encoding="utf-8")
    tree = ast.parse((PACKAGE / "api.py").read_text(encoding="utf-8"))
    (names,) = [
        ast.literal_eval(node.value)
        for node in tree.body
        if isinstance(node, ast.Assign)
        and [getattr(target, "id", None) for target in node.targets] == ["__all__"]
    ]
    shown = set(re.findall(r'id="vbi_bayes\.api\.(\w+)"', html))
    assert shown == set(names)


def test_layout_page_lists_every_module(build, config):
    site, result = build
    assert result.returncode == 0, result.stderr
    use_directory_urls = config.get("use_directory_urls", True)
    html = (site / built_path("layout.md", use_directory_urls)).read_text(encoding="utf-8")
    for path in PACKAGE.rglob("*.py"):
        if "__pycache__" in path.parts:
            continue
        folder = path.parent.relative_to(ROOT).as_posix()
        assert f"{folder}/" in html, folder
        if path.name != "__init__.py":  # a package's own docstring heads its section
            assert path.name in html, path


def test_readme_is_short():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, len(lines)


def github_slug(heading: str) -> str:
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def readme_links(text: str) -> list[str]:
    """Targets of the Markdown links and images of ``text``, outside code."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return re.findall(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", text)


def test_readme_links_resolve():
    text = README.read_text(encoding="utf-8")
    anchors = {github_slug(h) for h in re.findall(r"^#+ (.+)$", text, re.M)}
    targets = readme_links(text)
    assert any(t.startswith("docs/") for t in targets)  # it points at the documentation
    broken = []
    for target in targets:
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, fragment = target.partition("#")
        if not path:
            if fragment not in anchors:
                broken.append(target)
        elif not (ROOT / path).exists():
            broken.append(target)
    assert not broken, broken
