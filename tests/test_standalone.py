"""The repository stands alone: nothing in it cites or reads a file outside the repository.

The background numbers, derivations and checks behind the model live in docs/model.md,
"Reference notes" (sections R1 ... R6.3). An earlier notes file kept next to the repository
(in a sibling folder ``shared``) is not part of a clone, so a citation of it, or a path into
that folder, points a user at something they do not have, and code that opens such a path
fails on their machine. These tests scan every tracked text file (``git ls-files``; outside a
git checkout, every file under the root except caches and virtual environments) and fail
with the list of offending lines. They also check that every "docs/model.md §R..." citation
names a section that exists, so that a renumbering of the reference notes cannot leave
dangling pointers.

The forbidden strings are assembled from pieces so that this file does not match itself.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

NOTES_NAME = "MODEL" + "_NOTES"                      # the old notes file
SHARED_PATHS = ("../" + "shared", "/work/" + "shared")  # the folder outside the repository
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", ".pytest_cache", "node_modules", "build",
             "dist", ".cache", ".ipynb_checkpoints", ".mypy_cache", ".ruff_cache"}


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True,
                             check=True, timeout=60).stdout
        files = [ROOT / p for p in out.decode("utf-8", "surrogateescape").split("\0") if p]
        if files:
            return files
    except (OSError, subprocess.SubprocessError):
        pass
    files = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        files += [Path(dirpath) / f for f in filenames]
    return files


def _text_files():
    for path in _tracked_files():
        if path.is_symlink() or not path.is_file():
            continue
        raw = path.read_bytes()
        if b"\0" in raw[:8192]:
            continue  # binary (HDF5, images, npz)
        yield path, raw.decode("utf-8", errors="replace")


def _offending_lines(patterns) -> list[str]:
    me = Path(__file__).resolve()
    bad = []
    for path, text in _text_files():
        if path.resolve() == me:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if any(p in line for p in patterns):
                bad.append(f"{path.relative_to(ROOT).as_posix()}:{i}: {line.strip()[:140]}")
    return bad


def test_scan_sees_the_repository():
    # Guards the other tests against passing vacuously: the scan must see this package's
    # sources and the model chapter it checks citations against.
    names = {p.relative_to(ROOT).as_posix() for p, _ in _text_files()}
    assert "jwet/__init__.py" in names and "docs/model.md" in names


def test_no_citation_of_the_outside_notes_file():
    bad = _offending_lines([NOTES_NAME])
    assert not bad, (f"{len(bad)} line(s) cite the notes file outside the repository; cite "
                     "docs/model.md, 'Reference notes' (or the literature) instead:\n" + "\n".join(bad))


def test_nothing_reads_from_outside_the_repository():
    bad = _offending_lines(SHARED_PATHS)
    assert not bad, (f"{len(bad)} line(s) name a path in the folder outside the repository:\n"
                     + "\n".join(bad))


def test_reference_note_citations_resolve():
    # Every "docs/model.md §R2.3" (plain text) and "model.md#r2-3" (Markdown link) must name an
    # anchor <a id="r2-3"> of docs/model.md; ranges "§R4–R5" are checked at both ends.
    model = (ROOT / "docs" / "model.md").read_text(encoding="utf-8")
    anchors = set(re.findall(r'<a id="([^"]+)"></a>', model))
    cited = set()
    for path, text in _text_files():
        for m in re.finditer(r"model\.md\s+§(R\d+(?:\.\d+)?)(?:–(R\d+(?:\.\d+)?))?", text):
            cited |= {k.lower().replace(".", "-") for k in m.groups() if k}
        for m in re.finditer(r"model\.md#(r\d+(?:-\d+)?)\b", text):
            cited.add(m.group(1))
        if path.name == "model.md":
            cited |= set(re.findall(r"\]\(#(r\d+(?:-\d+)?)\)", text))
    missing = sorted(cited - anchors)
    assert not missing, f"cited reference-note sections without an anchor in docs/model.md: {missing}"


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q", "-n", "0"]))
