"""Message definitions for MCAP schemas, built as rosbag2_storage_mcap builds them.

The schema of a topic (encoding `ros2msg`) is the type's .msg text followed, for each
dependency not seen yet (depth first, sorted), by a line of 80 '=' , a line `MSG: pkg/Type`
and that type's .msg text. The .msg files come from the ament index (share/<pkg>/msg/).
The RIHS01 type hash comes from the type's .json description beside it.
"""

from __future__ import annotations

import functools
import importlib
import json
import re
from pathlib import Path
from typing import Any

from servo_fts.bag.errors import BagError

SEPARATOR = "=" * 80 + "\n"
_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPENAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")


def _split(typename: str) -> tuple[str, str]:
    m = _TYPENAME.match(typename)
    if not m:
        raise BagError(f"message type {typename!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2)


@functools.cache
def _share(pkg: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(pkg))
    except PackageNotFoundError:
        raise BagError(f"message package {pkg!r} is not installed (AMENT_PREFIX_PATH)") from None


@functools.cache
def msg_text(typename: str) -> str:
    pkg, name = _split(typename)
    path = _share(pkg) / "msg" / f"{name}.msg"
    try:
        return path.read_text()
    except FileNotFoundError:
        raise BagError(f"no message definition for {typename} at {path}") from None


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{pkg}/{t}")
    return sorted(deps)


@functools.cache
def full_definition(typename: str) -> str:
    """The complete ros2msg schema text of `typename` (e.g. 'sensor_msgs/msg/JointState')."""
    seen: set[str] = set()

    def rec(tn: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {typename} nests too deep")
        pkg, _ = _split(tn)
        text = msg_text(tn)
        out = text
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + SEPARATOR + f"MSG: {dep}\n" + rec(dep, depth + 1)
        return out

    return rec(typename, 0)


@functools.cache
def type_hash(typename: str) -> str:
    """RIHS01_... of the type as rosidl generated it ('' when unknown)."""
    pkg, name = _split(typename)
    try:
        doc = json.loads((_share(pkg) / "msg" / f"{name}.json").read_text())
    except (OSError, ValueError, BagError):
        return ""
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == f"{pkg}/msg/{name}":
            return str(entry.get("hash_string", ""))
    return ""


@functools.cache
def msg_class(typename: str) -> Any:
    """The rclpy message class of `typename`."""
    pkg, name = _split(typename)
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {typename} is not available in Python") from None
