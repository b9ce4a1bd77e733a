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

"""Command lines that mean what they say: the shared argument parser of the servo_fts tools.

* an unknown or misspelt option is an error naming it (no prefix abbreviations either: `--dur`
  must not silently become `--duration` today and something else tomorrow);
* every user error is one line `<prog>: error: <what is wrong>` on stderr and exit code 2, with no
  usage dump and no traceback;
* messages are cut to a bounded length, whatever the user passed.

These tools take no ROS arguments, so a stray `--ros-args` is refused like any other unknown
option (the nodes strip theirs with rclpy.utilities.remove_ros_args, servo_fts.nodes.runtime).
"""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

EXIT_USAGE = 2
MAX_MESSAGE = 400  # characters of one error line


def one_line(message: str, limit: int = MAX_MESSAGE) -> str:
    """`message` as a single line of at most `limit` characters."""
    text = " ".join(str(message).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def usage_error(prog: str, message: str) -> int:
    """Print the one-line user error and return the usage exit code."""
    print(f"{prog}: error: {one_line(message)}", file=sys.stderr)
    return EXIT_USAGE


class StrictParser(argparse.ArgumentParser):
    """argparse with exact option names and one-line errors (exit 2)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        sys.exit(usage_error(self.prog, f"{message} (see --help)"))


def parse_strict(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """parse_args, refusing unknown arguments by name (also when the parser is not a StrictParser)."""
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    return args
