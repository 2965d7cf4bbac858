"""The README stays true: its set-up commands are what CI runs, it stays a front door (≤ 15 KB) and every relative
link in it resolves. The docs site has its own checks (tests/guards/test_docs.py)."""
import re

from helpers.links import broken_links, relative_links
from helpers.paths import REPO

ROOT = REPO
README = ROOT / "README.md"
MAX_README_BYTES = 15_000


def _setup_commands() -> list[str]:
    text = README.read_text(encoding="utf-8")
    first = text.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", first, flags=re.S)]


def test_readme_has_two_setup_commands_and_ci_runs_them():
    cmds = _setup_commands()
    assert len(cmds) == 2
    demo, tests = cmds
    ci = (ROOT / ".ci" / "run").read_text()
    assert tests in ci
    assert "skinav_graph demo --out demo_out" in demo and "skinav_graph demo --out demo_out" in ci
    # the same exact versions: the lock, then the package without resolving anything again
    assert "pip install -r requirements.lock" in demo and "pip install -q -r requirements.lock" in ci
    assert "pip install --no-deps -e ." in demo and "pip install -q --no-deps -e ." in ci


def test_readme_is_a_front_door():
    size = len(README.read_bytes())
    assert size <= MAX_README_BYTES, f"README.md is {size} bytes (at most {MAX_README_BYTES}): move detail into docs/"


def test_every_relative_link_in_the_readme_resolves():
    links = relative_links(README)
    assert any(t.startswith("docs/") for _, t in links) and any(t.endswith(".png") for _, t in links)
    assert not broken_links(README)


def test_a_broken_link_is_found(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("# there\n")
    page.write_text("[a](there.md#x) [b](missing.md) `[c](in-code.md)` [d](https://example.org/x)\n"
                    "```\n[e](in-a-block.md)\n```\n![f](img/none.png)\n")
    assert [t for _, t in relative_links(page)] == ["there.md#x", "missing.md", "img/none.png"]
    assert broken_links(page, tmp_path) == ["page.md:1: missing.md", "page.md:5: img/none.png"]
