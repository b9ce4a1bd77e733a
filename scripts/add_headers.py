# Copyright 2026 servo_fts developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Put the Apache-2.0 copyright header on every source file that lacks it (idempotent).

    python scripts/add_headers.py            # add it where missing, print the files changed
    python scripts/add_headers.py --check    # only list the files without it; exit 1 if any
    python scripts/add_headers.py FILE ...   # just these files

The header is the one ament_copyright recognises for the package.xml license tag Apache-2.0: a
"Copyright <year> <holder>" line and the standard Apache boilerplate, as a comment block at the
top of the file (after a shebang or coding line): '#' comments in Python, '//' in C/C++. Source
files are those ament_copyright checks: Python and C/C++ under the package's source folders.
A file that already has a copyright notice with the Apache boilerplate is left alone, whatever
its year or holder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
YEAR = "2026"
HOLDER = "servo_fts developers"
SOURCE_DIRS = ("servo_fts", "test", "bench", "launch", "scripts", "firmware")
SOURCE_FILES = ("setup.py",)
PY_SUFFIXES = (".py",)
C_SUFFIXES = (".c", ".cc", ".cpp", ".cxx", ".h", ".hh", ".hpp", ".hxx", ".ino")
SKIP_DIRS = {"__pycache__", ".pytest_cache", "build", "install", "log", ".venv"}

BOILERPLATE = (
    'Licensed under the Apache License, Version 2.0 (the "License");',
    "you may not use this file except in compliance with the License.",
    "You may obtain a copy of the License at",
    "",
    "    http://www.apache.org/licenses/LICENSE-2.0",
    "",
    "Unless required by applicable law or agreed to in writing, software",
    'distributed under the License is distributed on an "AS IS" BASIS,',
    "WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.",
    "See the License for the specific language governing permissions and",
    "limitations under the License.",
)


def comment_prefix(path: Path) -> str | None:
    """Return the line-comment marker for a source file, or None when it is not a source file."""
    if path.suffix in PY_SUFFIXES:
        return "#"
    if path.suffix in C_SUFFIXES:
        return "//"
    return None


def header(prefix: str) -> str:
    lines = [f"Copyright {YEAR} {HOLDER}", "", *BOILERPLATE]
    return "".join(f"{prefix} {line}".rstrip() + "\n" for line in lines)


def source_files(root: Path = ROOT) -> list[Path]:
    """Return every source file that must carry the header, sorted."""
    out = [root / f for f in SOURCE_FILES if (root / f).is_file()]
    for d in SOURCE_DIRS:
        base = root / d
        if not base.is_dir():
            continue
        for p in base.rglob("*"):
            if p.is_file() and comment_prefix(p) and not SKIP_DIRS & set(p.relative_to(root).parts):
                out.append(p)
    return sorted(set(out))


def _preamble_end(lines: list[str]) -> int:
    """Return the number of leading lines that must stay first: a shebang and/or a coding line."""
    n = 0
    if lines and lines[0].startswith("#!"):
        n = 1
    if len(lines) > n and lines[n].startswith("#") and "coding" in lines[n] and n < 2:
        n += 1
    return n


def _comment_block(lines: list[str], start: int, prefix: str) -> list[str]:
    block = []
    for line in lines[start:]:
        stripped = line.strip()
        if not stripped.startswith(prefix):
            break
        block.append(stripped[len(prefix):].strip())
    return block


def problem(path: Path) -> str | None:
    """Return why `path` lacks the required header, or None when it has it."""
    prefix = comment_prefix(path)
    if prefix is None:
        return None
    lines = path.read_text(encoding="utf-8").splitlines()
    start = _preamble_end(lines)
    while start < len(lines) and not lines[start].strip():
        start += 1
    block = _comment_block(lines, start, prefix)
    if not block or not block[0].startswith("Copyright "):
        return "no copyright notice at the top"
    body = [b for b in block[1:] if b]
    want = [b.strip() for b in BOILERPLATE if b]
    if body[: len(want)] != want:
        return "copyright notice without the Apache-2.0 boilerplate"
    return None


def add_header(path: Path) -> bool:
    """Insert the header into `path` if it is missing; True when the file changed."""
    prefix = comment_prefix(path)
    if prefix is None or problem(path) is None:
        return False
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    n = _preamble_end([line.rstrip("\n") for line in lines])
    rest = "".join(lines[n:]).lstrip("\n")
    new = "".join(lines[:n]) + header(prefix) + ("\n" + rest if rest else "")
    path.write_text(new, encoding="utf-8")
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path, help="files to treat (default: every source file)")
    ap.add_argument("--check", action="store_true", help="only list files without the header")
    args = ap.parse_args(argv)
    files = [p.resolve() for p in args.files] or source_files()
    for p in files:
        if not p.is_file():
            print(f"add_headers: {p}: no such file", file=sys.stderr)
            return 2
    if args.check:
        bad = [(p, why) for p in files if (why := problem(p))]
        for p, why in bad:
            print(f"{p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}: {why}")
        return 1 if bad else 0
    for p in files:
        if add_header(p):
            print(f"added header: {p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
