"""The documentation: every page of docs/ is in the nav, the index leads to the four
places a newcomer looks for first, and the site builds with warnings as errors."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _nav_pages(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, list):
        return [p for item in node for p in _nav_pages(item)]
    if isinstance(node, dict):
        return [p for v in node.values() for p in _nav_pages(v)]
    raise TypeError(f"mkdocs.yml: a nav entry of type {type(node).__name__}")


def _config() -> dict:
    yaml = pytest.importorskip("yaml")
    return yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))


def test_every_page_is_in_the_nav():
    nav = _nav_pages(_config()["nav"])
    pages = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")
                   if not any(part.startswith("_") for part in p.relative_to(DOCS).parts))
    assert len(nav) == len(set(nav)), "a page is in the nav twice"
    assert sorted(nav) == pages, (set(pages) ^ set(nav))
    assert nav[0] == "index.md"


def test_index_leads_to_the_law_the_lmis_the_map_and_resume():
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    links = set(re.findall(r"\]\(([^)]+)\)", index))
    for target in ("sample-time.md#the-semi-implicit-law", "theory/lmis.md#the-blocks",
                   "formats/map.md", "campaigns.md#resume"):
        assert target in links, target
    # each of them is a page of the nav, and the build (below) checks every anchor
    nav = _nav_pages(_config()["nav"])
    assert {t.split("#")[0] for t in links if not t.startswith("http")} <= set(nav)


@pytest.mark.slow
def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                          str(ROOT / "mkdocs.yml"), "-d", str(site)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log
    assert "WARNING" not in log, log
    for page in _nav_pages(_config()["nav"]):
        stem = Path(page).with_suffix("")
        html = site / (stem.parent if stem.name == "index" else stem) / "index.html"
        assert html.is_file(), page
    # the API reference is generated from the tree: a layer's page documents its modules
    api = (site / "api" / "sim" / "index.html").read_text(encoding="utf-8")
    assert 'id="toolbox.sim.simulate.simulate_sampled"' in api
