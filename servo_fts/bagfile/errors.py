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

"""User-facing errors of the bag tools and the wrapper that turns them into a clean exit."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable


class BagError(Exception):
    """A problem the user can fix (bad path, bad bag, bad option); printed without a traceback."""


EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def cli(prog: str) -> Callable[[Callable[..., int | None]], Callable[..., int]]:
    """Wrap a `main(argv)`: BagError/ValueError/OSError become `prog: error: ...` and exit 2."""

    def deco(fn: Callable[..., int | None]) -> Callable[..., int]:
        @functools.wraps(fn)
        def wrapper(argv: list[str] | None = None) -> int:
            try:
                rc = fn(argv)
            except (BagError, ValueError, OSError) as exc:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                rc = EXIT_USAGE
            except KeyboardInterrupt:
                print(f"{prog}: interrupted", file=sys.stderr)
                rc = EXIT_INTERRUPTED
            return int(rc or 0)

        return wrapper

    return deco


def exit_with(main: Callable[[list[str] | None], int]) -> None:
    sys.exit(main(None))
