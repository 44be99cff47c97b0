"""The registry of kinds of loop: a scenario file's ``[scenario] kind`` names one.

Adding a kind is one folder here (a :class:`~harness.loop.kind.LoopKind`)
and one line in :data:`KINDS`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from harness.errors import ScenarioError
from harness.kinds.foc import FOC
from harness.kinds.phase_current import OPEN_LOOP, PHASE_CURRENT
from harness.kinds.speed_loop import SPEED_LOOP
from harness.loop.kind import LoopKind
from harness.schema import ScenarioHead, apply_overrides, overridden_sha256, plain_value, read_scenario_file

KINDS: MappingProxyType[str, LoopKind] = MappingProxyType(
    {kind.name: kind for kind in (SPEED_LOOP, PHASE_CURRENT, OPEN_LOOP, FOC)})
DEFAULT_KIND = SPEED_LOOP.name  # a file that names no kind (the first scenarios did not)


def kind_named(name: str) -> LoopKind:
    try:
        return KINDS[name]
    except KeyError:
        raise ScenarioError(f"unknown kind of loop {name!r}; allowed: {', '.join(KINDS)}") from None


def kind_of(scenario: ScenarioHead) -> LoopKind:
    return KINDS[scenario.kind]


def all_strategies() -> list[str]:
    """Every kind's strategies, each once (the CLI's choices; the scenario's kind says which apply)."""
    return list(dict.fromkeys(s for kind in KINDS.values() for s in kind.strategies))


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> ScenarioHead:
    """Parse and validate a scenario file (or a bundled scenario's name) by its kind; ScenarioError (one
    line) if anything is wrong. ``overrides``: dotted keys set over the file's tables
    (``{"controller.kp_nm_s_per_rad": 0.3}``, :func:`harness.schema.apply_overrides`; numpy's scalars and
    arrays taken as Python's numbers and lists), checked as the file is."""
    path, raw, sha256 = read_scenario_file(path)
    overrides = {key: plain_value(value) for key, value in (overrides or {}).items()}
    if overrides:
        raw, sha256 = apply_overrides(path, raw, overrides), overridden_sha256(sha256, overrides)
    scenario_table = raw.get("scenario", {})
    name = scenario_table.get("kind", DEFAULT_KIND) if isinstance(scenario_table, dict) else DEFAULT_KIND
    if not isinstance(name, str) or name not in KINDS:
        raise ScenarioError(f"{path}: [scenario] kind: expected one of {', '.join(KINDS)}, got {name!r}")
    scenario = KINDS[name].parse(path, raw, sha256)
    return replace(scenario, overrides=tuple(overrides.items())) if overrides else scenario
