"""holofc's version and the commit it was run from (`holofc --version`, the flight log).

The commit is read from the git checkout the package sits in (an editable install, as the
Makefile makes), from the files only (no git process: the flight log's header asks for
it at every log open): .git (a directory, or a worktree's "gitdir:" file), HEAD, the
branch's ref or packed-refs. Outside a checkout (a wheel) the commit is "unknown".
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

from holofc import __version__

__all__ = ["commit", "version_string"]

_SHA_RE = re.compile(r"^[0-9a-f]{40}$")


def _git_dir(start: Path) -> Path | None:
    for d in (start, *start.parents):
        g = d / ".git"
        if g.is_dir():
            return g
        if g.is_file():
            text = g.read_text(errors="replace").strip()
            if text.startswith("gitdir:"):
                p = Path(text[len("gitdir:"):].strip())
                return p if p.is_absolute() else (d / p).resolve()
    return None


def _read_ref(git: Path, ref: str) -> str | None:
    # a worktree keeps HEAD itself; branches live in the common dir
    common = git
    cf = git / "commondir"
    if cf.is_file():
        common = (git / cf.read_text().strip()).resolve()
    for base in (git, common):
        f = base / ref
        if f.is_file():
            sha = f.read_text().strip()
            if _SHA_RE.match(sha):
                return sha
    packed = common / "packed-refs"
    if packed.is_file():
        for line in packed.read_text(errors="replace").splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[1] == ref and _SHA_RE.match(parts[0]):
                return parts[0]
    return None


@functools.cache
def commit() -> str:
    """The 40-hex commit of the checkout holofc runs from, or "unknown"."""
    try:
        git = _git_dir(Path(__file__).resolve().parent)
        if git is None:
            return "unknown"
        head = (git / "HEAD").read_text().strip()
        if _SHA_RE.match(head):
            return head
        if head.startswith("ref:"):
            return _read_ref(git, head[4:].strip()) or "unknown"
    except OSError:
        pass
    return "unknown"


def version_string() -> str:
    """"0.1.0 (commit 6791b60...)": the package version and the full commit."""
    return f"{__version__} (commit {commit()})"
