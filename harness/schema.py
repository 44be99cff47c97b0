"""What every kind of scenario file shares: reading it, its common keys, and the strict checks.

Scenario files (``scenarios/*.toml``) are parsed with tomllib and validated
strictly by their kind's parser (a :class:`TableParser`): every problem is
reported as one line naming the file, the key and what is allowed, e.g.
``scenarios/x.toml: [controller] kp_nm_s_per_rad: expected a number > 0, got
-1``. See ``scenarios/README.md`` for the keys.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness import resources
from harness.criteria import Criterion, parse_criteria
from harness.errors import ScenarioError
from harness.faults.spec import FaultParser, FaultSpec
from harness.limits import MAX_PERIODS, MAX_SCENARIO_FILE_BYTES
from harness.loop.checks import FrameBudget
from harness.loop.roles import FrameRoles
from harness.wire.codec import Codec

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


#: What str.splitlines breaks a line at; a key of the file may hold any of them ("a\nb" = 1).
LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


def one_line(text: str) -> str:
    """``text`` with every line break escaped as Python writes it (``\\n``), so that an error stays one line."""
    return text.translate({ord(c): c.encode("unicode_escape").decode() for c in LINE_BREAKS})


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True)
class Key:
    check: Check
    required: bool = False


POSITIVE = number(0, low_open=True)
#: what the plant does with a command beyond what it can apply (harness.loop.side.LoopSide.step)
BAD_COMMAND_POLICIES = ("clip", "refuse", "fault")

#: The [scenario] keys of every kind (``kind`` itself is checked against the registry of kinds).
COMMON_SCENARIO_KEYS: dict[str, Key] = {
    "name": Key(text, required=True),
    "kind": Key(text),
    "description": Key(text),
    "source": Key(text),
    "duration_s": Key(number(0, 3600, low_open=True), required=True),
    # BenchControl.ControlPeriod carries whole microseconds in 16 bits
    "control_period_s": Key(number(1e-6, 65535e-6), required=True),
    "command_delay_periods": Key(integer(0, 100)),
    "answer_timeout_s": Key(POSITIVE),
    "startup_timeout_s": Key(POSITIVE),
    "watchdog_periods": Key(integer(1, 100000)),
    # the controller's own watchdog: no feedback for this long while RUNNING and it latches FAULT
    "controller_watchdog_s": Key(POSITIVE),
    # the frame budget (harness.loop.checks): bad frames tolerated, in all and in a row
    "bad_frames_pct": Key(number(0, 100)),
    "bad_frames_in_a_row": Key(integer(0, 1_000_000)),
    # a command beyond what the plant can apply: applied clipped, refused (the last command held) or a fault
    "bad_command": Key(choice(*BAD_COMMAND_POLICIES)),
    # realtime: the timing a run must hold, else it is marked so and hil exits 5 (none by default)
    "max_overruns_pct": Key(number(0, 100)),
    "max_tick_lateness_s": Key(POSITIVE),
}


@dataclass(frozen=True)
class Profile:
    """Piecewise-constant signal: ``initial`` until the first step, then each step's value."""

    initial: float
    steps: tuple[tuple[float, float], ...]  # (time_s, value), strictly increasing times

    def at_ticks(self, period_s: float, ticks: int, start: int = 0) -> np.ndarray:
        """Value at ticks start..ticks-1; a step at t applies from the first tick >= t."""
        values = np.full(ticks - start, self.initial, dtype=float)
        for tick, value in self.step_ticks(period_s):
            values[max(tick - start, 0):] = value
        return values

    def step_ticks(self, period_s: float) -> list[tuple[int, float]]:
        """(the first tick it applies at, value) of each step, in order."""
        return [(math.ceil(time_s / period_s - 1e-9), value) for time_s, value in self.steps]

    def cursor(self, period_s: float) -> ProfileCursor:
        """The profile tick by tick, in O(1) memory (a long run's reference)."""
        return ProfileCursor(self.initial, self.step_ticks(period_s))


class ProfileCursor:
    """A :class:`Profile`'s value at increasing ticks: ``at(k)``, k never decreasing."""

    def __init__(self, initial: float, steps: list[tuple[int, float]]) -> None:
        self.value = float(initial)
        self._steps = list(reversed(steps))

    def at(self, k: int) -> float:
        steps = self._steps
        while steps and steps[-1][0] <= k:
            self.value = float(steps.pop()[1])
        return self.value


@dataclass(frozen=True)
class ScenarioHead:
    """What every kind of scenario has: the [scenario] table's common keys and the file."""

    path: Path
    kind: str
    name: str
    description: str
    source: str
    duration_s: float
    control_period_s: float
    command_delay_periods: int
    answer_timeout_s: float
    startup_timeout_s: float
    watchdog_periods: int
    controller_watchdog_s: float
    bad_frames_pct: float
    bad_frames_in_a_row: int
    bad_command: str
    max_overruns_pct: float | None
    max_tick_lateness_s: float | None
    plant_preset: str
    faults: tuple[FaultSpec, ...]   # [[faults]] (harness.faults.spec)
    criteria: tuple[Criterion, ...]  # [criteria]: bands on the scores, checked after every run (harness.criteria)
    sha256: str
    raw: Mapping[str, Any]          # the tables in force: the file's, with the overrides applied
    overrides: tuple[tuple[str, Any], ...]  # (dotted key, value) set over the file (harness.kinds.load_scenario)

    @property
    def periods(self) -> int:
        """Control periods run; the trace holds periods + 1 ticks (t = 0 .. duration)."""
        return round(self.duration_s / self.control_period_s)

    @property
    def control_period_us(self) -> int:
        return round(self.control_period_s * 1e6)


def is_path(text: str) -> bool:
    """A scenario argument is a file's path if it has a slash or ends in ``.toml``; else it is the name of
    a bundled scenario, looked up in ``scenarios/`` only (``hil run ./x`` reads the file ``x``)."""
    return "/" in text or text.endswith(".toml")


def read_scenario_file(path: str | Path) -> tuple[Path, dict[str, Any], str]:
    """A scenario file (or the name of a bundled one, :func:`is_path`): its path, its tables and its sha256."""
    text = str(path)
    if not is_path(text):
        path = resources.scenario_path(text)
    else:
        path = Path(text)
        if len(path.parts) == 1 and not text.endswith(".toml"):
            path = path.absolute()  # ./x: a path still, for the controller process that is handed it
    try:
        if path.is_dir():
            raise ScenarioError(f"{path}: a folder, not a scenario file")
        if not path.is_file():
            raise ScenarioError(f"{path}: no such scenario file" if not path.exists()
                                else f"{path}: not a regular file (a scenario is a TOML file)")
        if path.stat().st_size > MAX_SCENARIO_FILE_BYTES:
            raise ScenarioError(f"{path}: {path.stat().st_size:,} bytes, more than a scenario file may have "
                                f"({MAX_SCENARIO_FILE_BYTES:,}, harness/limits.py)")
        data = path.read_bytes()
    except OSError as err:  # unreadable (permissions), or a path through a file
        raise ScenarioError(f"{path}: cannot read the scenario file: {err.strerror or err}") from err
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from err
    except RecursionError as err:  # tomllib parses nested arrays and tables recursively
        raise ScenarioError(f"{path}: not valid TOML here: nested too deep") from err
    if not isinstance(raw.get("scenario", {}), dict):
        raise ScenarioError(f"{path}: [scenario]: expected a table")
    return path, raw, hashlib.sha256(data).hexdigest()


def apply_overrides(path: Path, raw: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a scenario's tables with each dotted key set, as the file would set it:
    ``{"controller.kp_nm_s_per_rad": 0.3, "faults.0.seed": 7, "faults": []}`` (tables by name, arrays of tables
    and lists by index; one name replaces a whole table). The values are then checked by the kind's parser exactly as the file's are (an unknown key is the
    same one line); a key that names no place in the tables is a ScenarioError (one line) here."""
    tables = copy.deepcopy(raw)
    for key, value in overrides.items():
        parts = key.split(".") if isinstance(key, str) else []
        if not parts or not all(parts):
            raise ScenarioError(one_line(f"{path}: override {key!r}: expected a dotted key (e.g. "
                                         "controller.kp_nm_s_per_rad, or a whole table: faults)"))
        node: Any = tables
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            where = ".".join(parts[:depth]) or "the file"
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ScenarioError(one_line(f"{path}: override {key}: {where} has entries 0 to {len(node) - 1}, "
                                                 f"not {part!r}"))
                if last:
                    node[int(part)] = value
                else:
                    node = node[int(part)]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            else:
                raise ScenarioError(one_line(f"{path}: override {key}: {where} is a value ({node!r}), not a table"))
    return tables


def plain_value(value: Any) -> Any:
    """``value`` with numpy's scalars and arrays (a sweep's values) as the Python numbers and lists TOML has."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain_value(item) for item in value]
    if isinstance(value, Mapping):
        return {key: plain_value(item) for key, item in value.items()}
    return value


def toml_value(value: Any) -> str:
    """``value`` as TOML writes it (a number, a boolean, a string, a list or an inline table of them): what
    ``--set KEY=VALUE`` takes, so that a process the bench starts gets the same overrides."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for what JSON escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"{value!r} has no TOML form")


def parse_setting(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (a dotted key, a TOML value: ``controller.kp_nm_s_per_rad=0.3``, ``scenario.name="x"``);
    ValueError (one line) if it is not one."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"{text!r} is not KEY=VALUE (e.g. controller.kp_nm_s_per_rad=0.3)")
    try:
        return key.strip(), tomllib.loads(f"value = {value}")["value"]
    except tomllib.TOMLDecodeError:
        raise ValueError(f"{text!r}: {value!r} is not a TOML value (a string needs quotes: scenario.name=\"x\")")


def overridden_sha256(sha256: str, overrides: Mapping[str, Any]) -> str:
    """The sha256 a scenario with overrides is reported under: of its file's, then the overrides (sorted, as JSON)."""
    text = json.dumps(sorted(overrides.items()), default=repr)
    return hashlib.sha256(f"{sha256}\n{text}".encode()).hexdigest()


class TableParser:
    """The checks every kind's parser shares; a kind's subclass sets ``schema`` (table: keys),
    ``required_tables``, ``plant_sections`` (the [plant] sub-tables its plant parses itself), ``roles``
    (its frames, which ``[[faults]]`` may target), ``plant_fault_kinds`` (the plant faults its plant
    applies, :data:`harness.faults.spec.PLANT_KINDS`) and ``metric_units`` (its scores, which
    ``[criteria]`` may put bands on)."""

    schema: dict[str, dict[str, Key]]
    required_tables: tuple[str, ...] = ("scenario", "controller")
    plant_sections: tuple[str, ...] = ()
    roles: FrameRoles
    plant_fault_kinds: frozenset[str] = frozenset()
    metric_units: Mapping[str, str]

    def __init__(self, path: Path, raw: dict[str, Any], sha256: str) -> None:
        self.path, self.raw, self.sha256 = path, raw, sha256

    def fail(self, where: str, message: str) -> ScenarioError:
        return ScenarioError(one_line(f"{self.path}: {where}: {message}"))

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
        unknown = set(self.raw) - set(self.schema) - {"faults", "criteria"}
        if unknown:
            raise self.fail(f"[{sorted(unknown)[0]}]", f"unknown table; allowed: {', '.join(self.schema)}, "
                            "[[faults]], [criteria]")
        for name in self.required_tables:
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
        if round(periods) > MAX_PERIODS:
            raise self.fail("[scenario] duration_s", f"{duration_s:g} s of {period_s:g} s periods is {round(periods):,} "
                            f"periods, more than the {MAX_PERIODS:,} a run may take (harness/limits.py)")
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


    def head_fields(self, kind: str, head: dict[str, Any], duration_s: float, period_s: float,
                    plant_preset: str) -> dict[str, Any]:
        """The :class:`ScenarioHead` fields of a checked [scenario] table, with their defaults."""
        return {
            "path": self.path, "kind": kind, "name": head["name"], "description": head.get("description", ""),
            "source": head.get("source", ""), "duration_s": duration_s, "control_period_s": period_s,
            "command_delay_periods": head.get("command_delay_periods", 1),
            "answer_timeout_s": float(head.get("answer_timeout_s", 5.0)),
            "startup_timeout_s": float(head.get("startup_timeout_s", 30.0)),
            "watchdog_periods": head.get("watchdog_periods", 10),
            "controller_watchdog_s": float(head.get("controller_watchdog_s", head.get("answer_timeout_s", 5.0))),
            "bad_frames_pct": float(head.get("bad_frames_pct", FrameBudget.percent_of_periods)),
            "bad_frames_in_a_row": head.get("bad_frames_in_a_row", FrameBudget.in_a_row),
            "bad_command": head.get("bad_command", BAD_COMMAND_POLICIES[0]),
            "max_overruns_pct": _optional_float(head.get("max_overruns_pct")),
            "max_tick_lateness_s": _optional_float(head.get("max_tick_lateness_s")),
            "plant_preset": plant_preset, "sha256": self.sha256, "raw": self.raw, "overrides": (),
            "faults": self.faults(duration_s),
            "criteria": parse_criteria(self.raw.get("criteria"), self.metric_units, self.fail),
        }

    def faults(self, duration_s: float) -> tuple[FaultSpec, ...]:
        """The ``[[faults]]`` entries, checked against the kind's frames and plant."""
        parser = FaultParser(Codec(resources.dbc_path()), self.roles, self.plant_fault_kinds, duration_s, self.fail)
        return parser.parse(self.raw.get("faults"))
