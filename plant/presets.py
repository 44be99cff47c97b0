"""Preset files for the emulated drive (``plant/presets/*.toml``).

The presets are package data of ``plant`` and are found with importlib.resources, wherever
plant is installed (a wheel, or the checkout in an editable install). They are looked up
here rather than in harness.resources because plant is the layer below harness and does
not import it; harness.resources offers the same lookup with the bench's errors. Paths are
real files: plant must be installed unzipped, as pip installs it.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from plant.params import DriveParameters
from plant.rl_load import RlLoadParameters

#: The presets' folder (a Traversable: a Path unless plant is imported from a zip).
PRESET_DIR = resources.files(__package__) / "presets"


def preset_names() -> list[str]:
    """The bundled presets, sorted (empty if the presets are not installed)."""
    if not PRESET_DIR.is_dir():
        return []
    return sorted(entry.name.removesuffix(".toml") for entry in PRESET_DIR.iterdir()
                  if entry.name.endswith(".toml") and entry.is_file())


def preset_path(name: str) -> Path:
    """The file of the bundled preset ``name``; ValueError naming the bundled ones if there is none."""
    names = preset_names()
    if name not in names:
        raise ValueError(f"unknown plant preset {name!r}; allowed: {', '.join(names) or '(none installed)'}")
    path = PRESET_DIR / f"{name}.toml"
    if not isinstance(path, Path):
        raise ValueError(f"plant preset {name!r} is inside a zip ({path}); install plant unzipped (pip does)")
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
