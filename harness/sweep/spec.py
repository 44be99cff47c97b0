"""A sweep file (TOML): a base scenario, its strategies, its axes, and how the points are drawn from them.

.. code-block:: toml

    [sweep]
    name = "inertia_mismatch"
    description = "Table II's step, the plant's inertia +-50 % away from the one the PI was tuned for"
    scenario = "espina_table2_no_load"   # a bundled scenario's name, or a path (relative to this file)
    strategies = ["clamp", "conditioned"] # default: what hil compare runs for the scenario's kind
    sample = "grid"                       # every combination of the axes' values; or "random"
    # points = 200                        # random: how many points
    # seed = 1                            # random: the generator's seed (recorded in the results)
    # scores = ["overshoot", "settling_time_s"]  # what the page plots (default: Table II's columns)
    # keep_files = true                   # each run's frame log and trace (about 1 MB a run; default false)

    [settings]                            # scenario keys set at every point (as hil run --set)
    "scenario.duration_s" = 0.2

    [[axes]]
    path = "plant.motor.inertia_kg_m2"    # a scenario key, exactly as --set takes it
    relative = true                       # the values are factors of the base scenario's value
    linear = { start = 0.5, stop = 1.5, count = 11 }   # or log = {...}, or values = [...]

Each point is the base scenario with its axes' values set over it through the scenario-override API
(:func:`harness.kinds.load_scenario`): an axis path is checked exactly as a scenario key is, and a point is
fully determined by its values (``hil run SCENARIO --set PATH=VALUE ...`` gives the same run).
A random sample draws each axis independently: uniformly over a linear range, log-uniformly over a log range
(their ``count`` is not needed), uniformly among listed values (numpy's PCG64 seeded with ``seed``).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import InputError
from harness.schema import is_path, one_line

SAMPLES = ("grid", "random")
SWEEP_KEYS = {"name", "description", "scenario", "strategies", "sample", "points", "seed", "scores", "keep_files"}
AXIS_KEYS = {"path", "relative", "values", "linear", "log", "label"}
RANGE_KEYS = {"start", "stop", "count"}


class SweepError(InputError):
    """A sweep file that cannot be run (one line naming the file and the key)."""


@dataclass(frozen=True)
class Axis:
    """One swept scenario key: its values (``relative``: factors of the base scenario's value), and how they
    were given (``spacing``: ``values``, ``linear`` or ``log``; a random sample draws from the range)."""

    path: str
    values: tuple[float, ...]
    spacing: str
    relative: bool = False
    label: str = ""

    @property
    def title(self) -> str:
        """How plots and tables name it: its label, else its path (with "x" for a relative axis)."""
        return self.label or (f"{self.path} (x base)" if self.relative else self.path)

    @property
    def low(self) -> float:
        return min(self.values)

    @property
    def high(self) -> float:
        return max(self.values)


@dataclass(frozen=True)
class Point:
    """One point of the sweep: its index in the sweep's order and each axis's value (as given: a factor for a
    relative axis), by path."""

    index: int
    values: tuple[tuple[str, float], ...]

    def value(self, path: str) -> float:
        return dict(self.values)[path]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (:func:`load_sweep`)."""

    path: Path
    sha256: str
    name: str
    description: str
    scenario: str                   # the base scenario: a bundled name, or a file's path
    strategies: tuple[str, ...]     # empty: what hil compare runs for the scenario's kind
    sample: str
    seed: int | None
    sample_points: int | None
    settings: tuple[tuple[str, Any], ...]
    axes: tuple[Axis, ...]
    scores: tuple[str, ...] = ()    # what the page plots; empty: Table II's columns (harness.sweep.runner)
    keep_files: bool = False        # each run's frame log and trace, as hil run writes them

    def points(self) -> list[Point]:
        """Every point, in the sweep's order: the grid with the first axis slowest, or the random sample."""
        paths = [axis.path for axis in self.axes]
        if self.sample == "grid":
            combos = itertools.product(*(axis.values for axis in self.axes))
            return [Point(i, tuple(zip(paths, combo))) for i, combo in enumerate(combos)]
        rng = np.random.Generator(np.random.PCG64(self.seed))
        columns = [_draw(axis, rng, self.sample_points) for axis in self.axes]
        return [Point(i, tuple((path, float(column[i])) for path, column in zip(paths, columns)))
                for i in range(self.sample_points)]


def _draw(axis: Axis, rng: np.random.Generator, count: int) -> np.ndarray:
    if axis.spacing == "values":
        return np.asarray(axis.values)[rng.integers(0, len(axis.values), count)]
    if axis.spacing == "log":
        return np.exp(rng.uniform(math.log(axis.low), math.log(axis.high), count))
    return rng.uniform(axis.low, axis.high, count)


def load_sweep(path: str | Path) -> SweepSpec:
    """Parse and check a sweep file; a :class:`SweepError` (one line) if anything is wrong. The scenario and
    the axes' paths are checked against the scenario by :func:`harness.sweep.runner.plan_sweep`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SweepError(f"{path}: cannot read the sweep file: {err.strerror or err}") from err
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SweepError(one_line(f"{path}: not valid TOML: {err}")) from err

    def fail(where: str, message: str) -> SweepError:
        return SweepError(one_line(f"{path}: {where}: {message}"))

    unknown = set(raw) - {"sweep", "settings", "axes"}
    if unknown:
        raise fail(", ".join(sorted(unknown)), "unknown table; a sweep file has [sweep], [settings] and [[axes]]")
    head = raw.get("sweep")
    if not isinstance(head, dict):
        raise fail("[sweep]", "missing: it names the base scenario (scenario = \"espina_table2_no_load\")")
    for key in sorted(set(head) - SWEEP_KEYS):
        raise fail(f"[sweep] {key}", f"unknown key; allowed: {', '.join(sorted(SWEEP_KEYS))}")
    scenario = head.get("scenario")
    if not isinstance(scenario, str) or not scenario.strip():
        raise fail("[sweep] scenario", "expected a bundled scenario's name or a scenario file's path")
    if is_path(scenario) and not Path(scenario).is_absolute():
        scenario = str(path.parent / scenario)
    strategies = head.get("strategies", [])
    if not isinstance(strategies, list) or not all(isinstance(s, str) for s in strategies):
        raise fail("[sweep] strategies", "expected a list of strategy names")
    if len(set(strategies)) != len(strategies):
        raise fail("[sweep] strategies", "a strategy given twice")
    sample = head.get("sample", "grid")
    if sample not in SAMPLES:
        raise fail("[sweep] sample", f"expected one of {', '.join(SAMPLES)}, got {sample!r}")
    seed = head.get("seed")
    points = head.get("points")
    if sample == "random":
        if not _whole(points, 1):
            raise fail("[sweep] points", "a random sample needs points = N (a whole number, 1 or more)")
        if not _whole(seed, 0):
            raise fail("[sweep] seed", "a random sample needs seed = N (a whole number, 0 or more): the report "
                                       "records it and the same seed draws the same points")
    else:
        for key in ("points", "seed"):
            if key in head:
                raise fail(f"[sweep] {key}", "only for sample = \"random\" (a grid takes every combination)")
    settings = raw.get("settings", {})
    if not isinstance(settings, dict):
        raise fail("[settings]", "expected a table of scenario keys (\"scenario.duration_s\" = 0.2)")
    flat_settings = tuple(_flatten(settings))
    axes_raw = raw.get("axes")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise fail("[[axes]]", "missing: at least one axis (path = \"plant.motor.inertia_kg_m2\", values = [...])")
    axes = tuple(_axis(fail, i, axis, sample) for i, axis in enumerate(axes_raw))
    seen = [axis.path for axis in axes]
    for axis_path in seen:
        if seen.count(axis_path) > 1:
            raise fail(f"[[axes]] {axis_path}", "swept twice")
        if axis_path in dict(flat_settings):
            raise fail(f"[[axes]] {axis_path}", "also set in [settings]")
    scores = head.get("scores", [])
    if not isinstance(scores, list) or ("scores" in head and not scores) or not all(isinstance(s, str) for s in scores):
        raise fail("[sweep] scores", "expected a list of score names (overshoot, settling_time_s, ...)")
    keep_files = head.get("keep_files", False)
    if not isinstance(keep_files, bool):
        raise fail("[sweep] keep_files", "expected true or false")
    name = head.get("name", path.stem)
    description = head.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise fail(f"[sweep] {key}", "expected a string")
    return SweepSpec(path=path, sha256=hashlib.sha256(data).hexdigest(), name=name, description=description,
                     scenario=scenario, strategies=tuple(strategies), sample=sample,
                     seed=seed if sample == "random" else None, sample_points=points if sample == "random" else None,
                     settings=flat_settings, axes=axes, scores=tuple(scores), keep_files=keep_files)


def _whole(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _flatten(table: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """[settings] as dotted keys: ``"scenario.duration_s" = 0.2`` and ``[settings.scenario] duration_s = 0.2``
    alike."""
    flat: list[tuple[str, Any]] = []
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            flat += _flatten(value, dotted + ".")
        else:
            flat.append((dotted, value))
    return flat


def _axis(fail, i: int, raw: Any, sample: str) -> Axis:
    """One [[axes]] table; a random sample draws from a range, which then needs no count."""
    where = f"[[axes]] #{i + 1}"
    if not isinstance(raw, dict):
        raise fail(where, "expected a table")
    axis_path = raw.get("path")
    if not isinstance(axis_path, str) or not axis_path:
        raise fail(where, "path: expected a scenario key (plant.motor.inertia_kg_m2)")
    where = f"[[axes]] {axis_path}"
    for key in sorted(set(raw) - AXIS_KEYS):
        raise fail(where, f"unknown key {key!r}; allowed: {', '.join(sorted(AXIS_KEYS))}")
    given = [key for key in ("values", "linear", "log") if key in raw]
    if len(given) != 1:
        raise fail(where, "give exactly one of values = [...], linear = {start, stop, count}, "
                          "log = {start, stop, count}")
    spacing = given[0]
    if spacing == "values":
        values = raw["values"]
        if not isinstance(values, list) or not values or not all(_real(v) for v in values):
            raise fail(where, "values: expected a list of numbers")
        values = [float(v) for v in values]
        if len(set(values)) != len(values):
            raise fail(where, "values: a value given twice")
    else:
        span = raw[spacing]
        needed = RANGE_KEYS if sample == "grid" else RANGE_KEYS - {"count"}
        if not isinstance(span, dict) or not needed <= set(span) <= RANGE_KEYS:
            raise fail(where, f"{spacing}: expected {{ start = ..., stop = ...{', count = ...' * (sample == 'grid')} }}")
        start, stop, count = span["start"], span["stop"], span.get("count", 2)
        if not (_real(start) and _real(stop)) or start == stop:
            raise fail(where, f"{spacing}: start and stop: two different numbers")
        if not _whole(count, 2):
            raise fail(where, f"{spacing}: count: a whole number, 2 or more")
        if spacing == "log":
            if start <= 0 or stop <= 0:
                raise fail(where, "log: start and stop must be > 0")
            values = np.geomspace(start, stop, count).tolist()
        else:
            values = np.linspace(start, stop, count).tolist()
    relative = raw.get("relative", False)
    if not isinstance(relative, bool):
        raise fail(where, "relative: expected true or false")
    label = raw.get("label", "")
    if not isinstance(label, str):
        raise fail(where, "label: expected a string")
    return Axis(path=axis_path, values=tuple(values), spacing=spacing, relative=relative, label=label)


def _real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
