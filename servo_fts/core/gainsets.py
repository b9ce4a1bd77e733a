"""Gain sets: one YAML file per set in config/, in ROS 2 params-file form, so the same file is
both `--params-file` for the controller node and the input of the simulator and campaign.

    controller:
      ros__parameters:
        controller_type: adftsmc2
        adftsmc2: {kp: 30.0, ...}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from servo_fts.core.laws import LAW_NAMES, make_gains

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
GAIN_SETS = ("thesis", "retuned")


def config_dir() -> Path:
    """config/ of a source checkout, else share/servo_fts/config of an install."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("servo_fts")) / "config"
    except Exception:
        raise FileNotFoundError(f"no config directory at {CONFIG_DIR} and servo_fts is not installed") from None


def gain_set_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        return p
    if name_or_path not in GAIN_SETS:
        raise ValueError(f"gain set: unknown {name_or_path!r}, expected one of {GAIN_SETS} or a .yaml path")
    return config_dir() / f"gains_{name_or_path}.yaml"


def read_yaml(path: Path, what: str) -> Any:
    """A YAML document; FileNotFoundError / ValueError with a one-line reason naming `what`."""
    try:
        return yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML: {exc}") from None


def read_params_file(path: Path, node: str = "controller") -> dict[str, Any]:
    """The ros__parameters mapping of `node` (or of '/**') in a ROS 2 params file."""
    doc = read_yaml(path, "gain set file")
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a mapping of node names")
    for key in (node, "/" + node, "/**"):
        if isinstance(doc.get(key), dict) and isinstance(doc[key].get("ros__parameters"), dict):
            return doc[key]["ros__parameters"]
    raise ValueError(f"{path}: no '{node}: ros__parameters:' section")


def load_gain_set(name_or_path: str) -> dict[str, Any]:
    """law name -> gains dataclass for every law; laws the file omits get their defaults."""
    path = gain_set_path(name_or_path)
    params = read_params_file(path)
    out = {}
    for law in LAW_NAMES:
        values = params.get(law, {})
        if not isinstance(values, dict):
            raise ValueError(f"{path}: {law}: expected a mapping of gains")
        out[law] = make_gains(law, values)
    return out
