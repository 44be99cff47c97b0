"""Preset files for the emulated drive (``plant/presets/*.toml``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from plant.params import DriveParameters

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
