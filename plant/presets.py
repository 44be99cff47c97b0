"""Preset files for the emulated drive (``plant/presets/*.toml``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from plant.params import DriveParameters
from plant.rl_load import RlLoadParameters

PRESET_DIR = Path(__file__).resolve().parent / "presets"


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def preset_path(name: str) -> Path:
    path = PRESET_DIR / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown plant preset {name!r}; allowed: {', '.join(preset_names())}")
    return path


def load_preset(name: str) -> DriveParameters:
    """Load ``plant/presets/NAME.toml`` into DriveParameters (ValueError if invalid)."""
    path = preset_path(name)
    with path.open("rb") as f:
        tables = tomllib.load(f)
    try:
        return DriveParameters.from_mapping(tables)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def load_rl_preset(name: str) -> RlLoadParameters:
    """Load ``plant/presets/NAME.toml``, one ``[rl_load]`` table, into RlLoadParameters (ValueError if invalid)."""
    path = preset_path(name)
    with path.open("rb") as f:
        tables = tomllib.load(f)
    if set(tables) != {"rl_load"}:
        raise ValueError(f"{path}: not an RL-load preset (expected one [rl_load] table)")
    try:
        return RlLoadParameters.from_mapping(tables["rl_load"])
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err
