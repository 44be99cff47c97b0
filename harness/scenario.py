"""Scenario files (``scenarios/*.toml``): parsed with tomllib, validated strictly.

Every problem is reported as one line naming the file, the key and what is
allowed, e.g. ``scenarios/x.toml: [controller] kp_nm_s_per_rad: expected a
number > 0, got -1``. See ``scenarios/README.md`` for the keys.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.controllers import STRATEGIES, PiGains, SpeedControllerSettings
from harness.errors import ScenarioError
from harness.scoring import StepScoreSettings
from plant.params import DriveParameters
from plant.presets import load_preset

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
KINDS = ("speed_loop", "phase_current", "open_loop")  # the last two: harness.phase_scenario

# A check returns None when the value is fine, else what was expected.
Check = Callable[[Any], str | None]


def number(low: float = -math.inf, high: float = math.inf, *, low_open: bool = False) -> Check:
    def check(value: Any) -> str | None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        ok = ok and (value > low if low_open else value >= low) and value <= high
        if ok:
            return None
        bounds = [f"{'>' if low_open else '>='} {low:g}" if low > -math.inf else "", f"<= {high:g}" if high < math.inf else ""]
        return "a number " + " and ".join(b for b in bounds if b) if any(bounds) else "a number"
    return check


def integer(low: int, high: int) -> Check:
    def check(value: Any) -> str | None:
        if isinstance(value, int) and not isinstance(value, bool) and low <= value <= high:
            return None
        return f"an integer from {low} to {high}"
    return check


def text(value: Any) -> str | None:
    return None if isinstance(value, str) else "a string"


def boolean(value: Any) -> str | None:
    return None if isinstance(value, bool) else "true or false"


def choice(*allowed: str) -> Check:
    def check(value: Any) -> str | None:
        return None if value in allowed else "one of " + ", ".join(allowed)
    return check


def fraction_pair(value: Any) -> str | None:
    if (isinstance(value, list) and len(value) == 2 and all(number(0, 1)(v) is None for v in value)
            and value[0] < value[1]):
        return None
    return "a pair [low, high] of fractions with 0 <= low < high <= 1"


@dataclass(frozen=True)
class Key:
    check: Check
    required: bool = False


POSITIVE = number(0, low_open=True)

#: The [scenario] keys of every kind, after its ``name`` and ``kind``.
COMMON_SCENARIO_KEYS: dict[str, Key] = {
    "description": Key(text),
    "source": Key(text),
    "duration_s": Key(number(0, 3600, low_open=True), required=True),
    # BenchControl.ControlPeriod carries whole microseconds in 16 bits
    "control_period_s": Key(number(1e-6, 65535e-6), required=True),
    "command_delay_periods": Key(integer(0, 100)),
    "answer_timeout_s": Key(POSITIVE),
    "startup_timeout_s": Key(POSITIVE),
}

SCHEMA: dict[str, dict[str, Key]] = {
    "scenario": {
        "name": Key(text, required=True),
        "kind": Key(choice("speed_loop")),  # phase_current and open_loop: harness.phase_scenario
        **COMMON_SCENARIO_KEYS,
        "watchdog_periods": Key(integer(1, 100000)),
        "initial_speed_rad_s": Key(number()),
    },
    "plant": {"preset": Key(text)},
    "reference": {
        "initial_rad_s": Key(number()),
        "steps": Key(lambda v: None),  # checked by _profile
    },
    "load": {"initial_nm": Key(number()), "steps": Key(lambda v: None)},
    "controller": {
        "kp_nm_s_per_rad": Key(POSITIVE, required=True),
        "ki_nm_per_rad": Key(POSITIVE, required=True),
        "torque_limit_nm": Key(POSITIVE),
        "prefilter": Key(boolean),
        "clamp_limit_nm": Key(POSITIVE),
        "dead_zone_limit_nm": Key(POSITIVE),
        "dead_zone_gain": Key(POSITIVE),
        "tracking_time_constant_s": Key(POSITIVE),
        "tracking_gain": Key(number(0, 1, low_open=True)),
    },
    "scoring": {
        "step_time_s": Key(number(0)),
        "rise_time_limits": Key(fraction_pair),
        "settling_band": Key(number(0, 1, low_open=True)),
        "settling_band_basis": Key(choice("final_value", "step")),
        "final_value": Key(choice("target", "last_sample")),
    },
    "paper": {"table": Key(text), "results": Key(lambda v: None)},
}
REQUIRED_TABLES = ("scenario", "controller")
PLANT_SECTIONS = ("motor", "current_loop", "converter", "limits", "integration")
PAPER_METRICS = ("rise_time_ms", "peak_time_ms", "overshoot_rad_s", "settling_time_ms")


@dataclass(frozen=True)
class Profile:
    """Piecewise-constant signal: ``initial`` until the first step, then each step's value."""

    initial: float
    steps: tuple[tuple[float, float], ...]  # (time_s, value), strictly increasing times

    def at_ticks(self, period_s: float, ticks: int) -> np.ndarray:
        """Value at ticks 0..ticks-1; a step at t applies from the first tick >= t."""
        values = np.full(ticks, self.initial, dtype=float)
        for time_s, value in self.steps:
            values[math.ceil(time_s / period_s - 1e-9):] = value
        return values


@dataclass(frozen=True)
class ScenarioHead:
    """What every kind of scenario has: the [scenario] table's common keys and the file."""

    path: Path
    name: str
    description: str
    source: str
    duration_s: float
    control_period_s: float
    command_delay_periods: int
    answer_timeout_s: float
    startup_timeout_s: float
    plant_preset: str
    sha256: str
    raw: Mapping[str, Any]

    @property
    def periods(self) -> int:
        """Control periods run; the trace holds periods + 1 ticks (t = 0 .. duration)."""
        return round(self.duration_s / self.control_period_s)

    @property
    def control_period_us(self) -> int:
        return round(self.control_period_s * 1e6)


@dataclass(frozen=True)
class Scenario(ScenarioHead):
    """A speed-loop scenario (Espina et al.)."""

    watchdog_periods: int
    initial_speed_rad_s: float
    plant: DriveParameters
    reference: Profile
    load: Profile
    controller: SpeedControllerSettings
    step_time_s: float
    step_start_rad_s: float
    step_target_rad_s: float
    scoring: StepScoreSettings
    final_value_is_target: bool
    paper_table: str
    paper_results: Mapping[str, Mapping[str, float]]
    kind = "speed_loop"


def load_scenario(path: str | Path) -> Scenario:
    """Parse and validate a scenario file; ScenarioError (one line) if anything is wrong."""
    path = Path(path)
    if not path.is_file():
        bundled = SCENARIO_DIR / f"{path}.toml" if path.suffix == "" else None
        if bundled is None or not bundled.is_file():
            names = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
            raise ScenarioError(f"{path}: no such scenario file (bundled scenarios: {names})")
        path = bundled
    data = path.read_bytes()
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from err
    head = raw.get("scenario", {})
    if not isinstance(head, dict):
        raise ScenarioError(f"{path}: [scenario]: expected a table")
    kind = head.get("kind", "speed_loop")
    if kind not in KINDS:
        raise ScenarioError(f"{path}: [scenario] kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    if kind != "speed_loop":
        from harness.phase_scenario import PhaseParser  # it builds on this module

        return PhaseParser(path, raw, hashlib.sha256(data).hexdigest()).scenario()
    return TableParser(path, raw, hashlib.sha256(data).hexdigest()).scenario()


class TableParser:
    schema = SCHEMA
    plant_sections = PLANT_SECTIONS

    def __init__(self, path: Path, raw: dict[str, Any], sha256: str) -> None:
        self.path, self.raw, self.sha256 = path, raw, sha256

    def fail(self, where: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.path}: {where}: {message}")

    def table(self, name: str) -> dict[str, Any]:
        table = self.raw.get(name, {})
        if not isinstance(table, dict):
            raise self.fail(f"[{name}]", "expected a table")
        schema = self.schema[name]
        for key, value in table.items():
            if name == "plant" and key in self.plant_sections:
                continue
            if key not in schema:
                extra = list(self.plant_sections) if name == "plant" else []
                raise self.fail(f"[{name}] {key}", f"unknown key; allowed: {', '.join(list(schema) + extra)}")
            expected = schema[key].check(value)
            if expected:
                raise self.fail(f"[{name}] {key}", f"expected {expected}, got {value!r}")
        for key, spec in schema.items():
            if spec.required and key not in table:
                raise self.fail(f"[{name}] {key}", "missing (required)")
        return table

    def head(self) -> tuple[dict[str, Any], float, float]:
        """The [scenario] table, checked with the tables present; its duration and period."""
        unknown = set(self.raw) - set(self.schema)
        if unknown:
            raise self.fail(f"[{sorted(unknown)[0]}]", f"unknown table; allowed: {', '.join(self.schema)}")
        for name in REQUIRED_TABLES:
            if name not in self.raw:
                raise self.fail(f"[{name}]", "missing (required table)")
        head = self.table("scenario")
        duration_s = float(head["duration_s"])
        period_s = float(head["control_period_s"])
        if abs(period_s * 1e6 - round(period_s * 1e6)) > 1e-6:
            raise self.fail("[scenario] control_period_s", f"must be a whole number of microseconds, got {period_s!r}")
        periods = duration_s / period_s
        if abs(periods - round(periods)) > 1e-6 * periods or round(periods) < 2:
            raise self.fail("[scenario] duration_s", f"must be a whole number (>= 2) of control periods "
                            f"({period_s:g} s), got {duration_s:g} s")
        return head, duration_s, period_s

    def profile(self, name: str, initial_key: str, value_key: str, duration_s: float,
                value_check: Check = number()) -> Profile:
        """A piecewise-constant signal from ``initial_key`` and ``steps``; each step's value meets ``value_check``."""
        table = self.table(name)
        steps = table.get("steps", [])
        where = f"[{name}] steps"
        if not isinstance(steps, list):
            raise self.fail(where, f"expected a list of {{ time_s = ..., {value_key} = ... }} tables")
        parsed: list[tuple[float, float]] = []
        for i, step in enumerate(steps):
            if not isinstance(step, dict) or set(step) != {"time_s", value_key}:
                raise self.fail(f"{where}[{i}]", f"expected {{ time_s = ..., {value_key} = ... }}, got {step!r}")
            for key, check in (("time_s", number(0, duration_s)), (value_key, value_check)):
                expected = check(step[key])
                if expected:
                    raise self.fail(f"{where}[{i}] {key}", f"expected {expected}, got {step[key]!r}")
            if parsed and step["time_s"] <= parsed[-1][0]:
                raise self.fail(f"{where}[{i}] time_s", "step times must increase")
            parsed.append((float(step["time_s"]), float(step[value_key])))
        return Profile(float(table.get(initial_key, 0.0)), tuple(parsed))

    def scenario(self) -> Scenario:
        head, duration_s, period_s = self.head()
        plant_table = self.table("plant")
        preset = plant_table.get("preset", "espina_table1")
        try:
            plant = DriveParameters.from_mapping(
                {k: v for k, v in plant_table.items() if k in PLANT_SECTIONS}, base=load_preset(preset)
            )
        except ValueError as err:
            raise self.fail("[plant]", str(err)) from err

        reference = self.profile("reference", "initial_rad_s", "speed_rad_s", duration_s)
        load = self.profile("load", "initial_nm", "torque_nm", duration_s)
        controller = self.controller(plant, period_s)
        scoring_table = self.table("scoring")
        step_time_s, start, target = self.scored_step(reference, scoring_table)
        try:
            scoring = StepScoreSettings(
                rise_time_limits=tuple(scoring_table.get("rise_time_limits", (0.1, 0.9))),
                settling_band=scoring_table.get("settling_band", 0.005),
                settling_band_basis=scoring_table.get("settling_band_basis", "final_value"),
            )
        except ValueError as err:
            raise self.fail("[scoring]", str(err)) from err
        paper_table, paper_results = self.paper()
        return Scenario(
            path=self.path, name=head["name"], description=head.get("description", ""),
            source=head.get("source", ""), duration_s=duration_s, control_period_s=period_s,
            command_delay_periods=head.get("command_delay_periods", 1),
            answer_timeout_s=float(head.get("answer_timeout_s", 5.0)),
            startup_timeout_s=float(head.get("startup_timeout_s", 30.0)),
            watchdog_periods=head.get("watchdog_periods", 10),
            initial_speed_rad_s=float(head.get("initial_speed_rad_s", 0.0)),
            plant_preset=preset, plant=plant, reference=reference,
            load=load, controller=controller, step_time_s=step_time_s, step_start_rad_s=start,
            step_target_rad_s=target, scoring=scoring,
            final_value_is_target=scoring_table.get("final_value", "target") == "target", paper_table=paper_table, paper_results=paper_results,
            sha256=self.sha256, raw=self.raw,
        )

    def controller(self, plant: DriveParameters, period_s: float) -> SpeedControllerSettings:
        table = self.table("controller")
        try:
            return SpeedControllerSettings(
                gains=PiGains(float(table["kp_nm_s_per_rad"]), float(table["ki_nm_per_rad"])),
                torque_limit_nm=float(table.get("torque_limit_nm", plant.limits.torque_limit_nm)),
                period_s=period_s,
                prefilter=table.get("prefilter", True),
                clamp_limit_nm=table.get("clamp_limit_nm"),
                dead_zone_limit_nm=table.get("dead_zone_limit_nm"),
                dead_zone_gain=table.get("dead_zone_gain"),
                tracking_time_constant_s=table.get("tracking_time_constant_s"),
                **({"tracking_gain": float(table["tracking_gain"])} if "tracking_gain" in table else {}),
            )
        except ValueError as err:
            raise self.fail("[controller]", str(err)) from err

    def scored_step(self, reference: Profile, table: dict[str, Any]) -> tuple[float, float, float]:
        """(time, start value, target) of the reference step that is scored."""
        if not reference.steps:
            raise self.fail("[reference] steps", "at least one step is needed to score a step response")
        times = [t for t, _ in reference.steps]
        step_time_s = float(table.get("step_time_s", times[0]))
        if step_time_s not in times:
            raise self.fail("[scoring] step_time_s", f"must be one of the reference step times {times}, "
                            f"got {step_time_s!r}")
        i = times.index(step_time_s)
        start = reference.steps[i - 1][1] if i else reference.initial
        return step_time_s, start, reference.steps[i][1]

    def paper(self) -> tuple[str, dict[str, dict[str, float]]]:
        table = self.table("paper")
        results = table.get("results", {})
        if not isinstance(results, dict):
            raise self.fail("[paper] results", "expected a table of strategy tables")
        parsed: dict[str, dict[str, float]] = {}
        for strategy, metrics in results.items():
            where = f"[paper.results.{strategy}]"
            if strategy not in STRATEGIES:
                raise self.fail(where, f"unknown strategy; allowed: {', '.join(STRATEGIES)}")
            if not isinstance(metrics, dict):
                raise self.fail(where, "expected a table")
            for key, value in metrics.items():
                if key not in PAPER_METRICS:
                    raise self.fail(f"{where} {key}", f"unknown key; allowed: {', '.join(PAPER_METRICS)}")
                expected = number()(value)
                if expected:
                    raise self.fail(f"{where} {key}", f"expected {expected}, got {value!r}")
            parsed[strategy] = {k: float(v) for k, v in metrics.items()}
        return table.get("table", ""), parsed
