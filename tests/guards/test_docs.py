"""The docs site stays true without building it (CI builds it strict, .ci/run): the generated configuration
reference is current, every relative link resolves, and every module of the package is on its layer's API page."""
from __future__ import annotations

import pytest

import pkgutil
import re
import runpy
import subprocess
import sys

import skinav_graph
from helpers.links import ROOT, broken_links

DOCS = ROOT / "docs"


@pytest.mark.slow
def test_configuration_reference_is_in_sync():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_config_reference.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_relative_link_in_the_docs_resolves():
    pages = sorted(DOCS.rglob("*.md"))
    assert len(pages) > 20
    bad = [b for page in pages if "_build" not in page.parts for b in broken_links(page)]
    assert not bad, "\n".join(bad)


def test_every_repository_path_named_in_the_docs_exists():
    """tests/…, scripts/…, configs/… and examples/… named in the pages (commands, test files) are still there: the docs
    name files by path, and a move would leave them pointing nowhere."""
    pages = [p for p in sorted(DOCS.rglob("*.md")) if "_build" not in p.parts and p.parent.name != "api"]
    pages.append(ROOT / "README.md")
    named = {(page.relative_to(ROOT), m.rstrip(".,;:)")) for page in pages
             for m in re.findall(r"(?<![\w/.])((?:tests|scripts|configs|examples)/[\w./-]+)", page.read_text(encoding="utf-8"))}
    assert len(named) > 20
    missing = sorted(f"{page}: {path}" for page, path in named if not (ROOT / path).exists())
    assert not missing, "\n".join(missing)


def test_the_api_index_lists_every_generated_layer_page():
    """docs/conf.py writes one page per layer package at every build; the index's toctree must list each."""
    pages = runpy.run_path(str(DOCS / "conf.py"))["_api_pages"]()
    index = (DOCS / "api" / "index.md").read_text(encoding="utf-8")
    toctree = index.split("```{toctree}", 1)[1].split("```", 1)[0]
    listed = [line.strip() for line in toctree.splitlines()[1:] if line.strip() and not line.startswith(":")]
    assert sorted(listed) == sorted(pages), f"docs/api/index.md lists {listed}, the layer pages are {sorted(pages)}"
    modules = {"skinav_graph"} | {m.name for m in pkgutil.walk_packages(skinav_graph.__path__, "skinav_graph.")
                                  if not any(p.startswith("_") for p in m.name.split(".")[1:])}
    documented = {m for text in pages.values() for m in re.findall(r"^\.\. automodule:: (\S+)", text, flags=re.M)}
    assert documented | {"skinav_graph"} == modules


def test_every_example_is_on_the_examples_page():
    page = (DOCS / "examples.md").read_text(encoding="utf-8")
    included = set(re.findall(r"^```\{literalinclude\} \.\./(examples/\S+\.py)$", page, flags=re.M))
    scripts = {p.relative_to(ROOT).as_posix() for p in (ROOT / "examples").glob("*.py")}
    assert scripts and included == scripts, f"docs/examples.md includes {sorted(included)}, examples/ has {sorted(scripts)}"
