"""Relative Markdown links of the README and the docs pages, and which of them point nowhere."""
from __future__ import annotations

import re
from pathlib import Path

from .paths import REPO as ROOT
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:")


def relative_links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every Markdown link or image in path that points into the repository (no scheme, not a
    bare #anchor), outside code blocks and code spans."""
    out, fence = [], False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.lstrip().startswith(("```", "~~~")):
            fence = not fence
            continue
        if fence:
            continue
        for target in _LINK.findall(re.sub(r"`[^`]*`", "", line)):
            if not _SCHEME.match(target) and not target.startswith("#"):
                out.append((number, target))
    return out


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    """'file:line: target' of every relative link in path whose file does not exist (anchors inside the docs are
    checked by the strict docs build)."""
    return [f"{path.relative_to(root)}:{number}: {target}" for number, target in relative_links(path)
            if not (path.parent / target.split("#", 1)[0]).exists()]
