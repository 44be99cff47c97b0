"""The bundled data (placeholder until packaging lands): the bench's DBC and the scenarios."""

from __future__ import annotations

from pathlib import Path

from harness.errors import ScenarioError

_ROOT = Path(__file__).resolve().parents[1]


def dbc_path() -> Path:
    return _ROOT / "dbc" / "hil_bench.dbc"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (_ROOT / "scenarios").glob("*.toml"))


def scenario_path(name: str) -> Path:
    path = _ROOT / "scenarios" / f"{name}.toml"
    if not path.is_file():
        raise ScenarioError(f"{name}: no such scenario file (bundled scenarios: {', '.join(scenario_names())})")
    return path
