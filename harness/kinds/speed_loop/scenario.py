"""Speed-loop scenario files (Espina et al.): ``kind = "speed_loop"`` (the default kind).

A speed reference (piecewise constant, its steps scored), a load torque
profile (its steps scored too: each step of either is an event,
:class:`SpeedEvent`), the plant preset with overrides, the speed PI's gains and its
anti-windup parameters, the scoring settings, and the paper's values of the
table the scenario reproduces. ``scenarios/README.md`` lists the keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from harness import resources
from harness.analysis.step import StepScoreSettings
from harness.controllers.speed import STRATEGIES, PiGains, SpeedControllerSettings
from harness.kinds.speed_loop.layout import FRAMES
from harness.kinds.speed_loop.scores import METRIC_UNITS
from harness.limits import substeps_allowed
from harness.schema import (COMMON_SCENARIO_KEYS, POSITIVE, Key, Profile, ScenarioHead, TableParser, boolean,
                            choice, fraction_pair, number, text)
from harness.wire.codec import Codec
from plant.params import DriveParameters
from plant.presets import load_preset

KIND = "speed_loop"
ANY = Key(lambda v: None)  # checked where it is read


def _strategy_list(value: Any) -> str | None:
    if isinstance(value, list) and value and all(v in STRATEGIES for v in value) and len(set(value)) == len(value):
        return None
    return "a non-empty list of distinct strategies from " + ", ".join(STRATEGIES)


SCHEMA: dict[str, dict[str, Key]] = {
    "scenario": {
        **COMMON_SCENARIO_KEYS,
        "initial_speed_rad_s": Key(number()),
        "strategies": Key(_strategy_list),
    },
    "plant": {"preset": Key(text)},
    "reference": {"initial_rad_s": Key(number()), "steps": ANY},
    "load": {"initial_nm": Key(number()), "steps": ANY},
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
        "recovery_band_rad_s": Key(POSITIVE),
    },
    "paper": {"table": Key(text), "results": ANY},
}
PLANT_SECTIONS = ("motor", "current_loop", "converter", "limits", "integration")
PAPER_METRICS = ("rise_time_ms", "peak_time_ms", "overshoot_rad_s", "settling_time_ms")


@dataclass(frozen=True)
class SpeedEvent:
    """One scored event of a speed-loop scenario: a step of ``[reference] steps`` or of ``[load] steps``.

    Its window runs from its first tick to the next event's (the run's end for the last): a reference
    step is scored as the scored step is (rise, peak, overshoot, settling, IAE; from the level before
    it), a load step by its speed dip, its recovery and its IAE (``scores.score_events``). A load step
    at the tick of a reference step is part of that reference step's event.

    ==================  =====  ===========================================================
    field               unit   meaning
    ==================  =====  ===========================================================
    index               -      1, 2, ... in time order
    kind                -      ``reference`` or ``load``
    time_s              s      the step's ``time_s`` in the file
    tick                -      the first tick it applies at (``Profile.step_ticks``)
    end_tick            -      the next event's first tick, or the run's ticks
    end_s               s      the next event's ``time_s``, or the run's duration
    reference_from      rad/s  the reference before the event, and after it (equal for a
    reference_to                 load step)
    load_from_nm        N.m    the load torque before the event, and after it (equal for a
    load_to_nm                   reference step without a load step)
    ==================  =====  ===========================================================
    """

    index: int
    kind: str
    time_s: float
    tick: int
    end_tick: int
    end_s: float
    reference_from: float
    reference_to: float
    load_from_nm: float
    load_to_nm: float

    @property
    def label(self) -> str:
        """``#2 load 0.64 -> 0 N.m at 300 ms``, ``#1 reference 0 -> 100 rad/s at 0 ms``."""
        load = f"load {self.load_from_nm:g} -> {self.load_to_nm:g} N.m"
        if self.kind == "load":
            what = load
        else:
            what = f"reference {self.reference_from:g} -> {self.reference_to:g} rad/s"
            what += f" with {load}" if self.load_from_nm != self.load_to_nm else ""
        return f"#{self.index} {what} at {self.time_s * 1e3:g} ms"


def events_of(reference: Profile, load: Profile, period_s: float, periods: int, duration_s: float
              ) -> tuple[SpeedEvent, ...]:
    """Every step of ``reference`` and of ``load`` as an event, in time order (a load step at a reference
    step's tick joins it), each window up to the next event."""
    at: dict[int, dict[str, Any]] = {}
    levels = {"reference": reference.initial, "load": load.initial}
    changes = sorted([(tick, 0, "reference", value, time_s) for (tick, value), (time_s, _) in
                      zip(reference.step_ticks(period_s), reference.steps)]
                     + [(tick, 1, "load", value, time_s) for (tick, value), (time_s, _) in
                        zip(load.step_ticks(period_s), load.steps)])
    for tick, _, which, value, time_s in changes:
        event = at.setdefault(tick, {"kind": which, "time_s": time_s, "reference": None, "load": None})
        event[which] = (levels[which], value)
        levels[which] = value
    ticks = sorted(at)
    found = []
    levels = {"reference": reference.initial, "load": load.initial}
    for i, tick in enumerate(ticks):
        event = at[tick]
        reference_from, reference_to = event["reference"] or (levels["reference"],) * 2
        load_from, load_to = event["load"] or (levels["load"],) * 2
        levels.update(reference=reference_to, load=load_to)
        last = i + 1 == len(ticks)
        found.append(SpeedEvent(
            index=i + 1, kind=event["kind"], time_s=float(event["time_s"]), tick=tick,
            end_tick=periods + 1 if last else ticks[i + 1], end_s=duration_s if last else at[ticks[i + 1]]["time_s"],
            reference_from=float(reference_from), reference_to=float(reference_to), load_from_nm=float(load_from),
            load_to_nm=float(load_to)))
    return tuple(found)


@dataclass(frozen=True)
class Scenario(ScenarioHead):
    """A speed-loop scenario (Espina et al.)."""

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
    #: every reference and load step, scored each (:class:`SpeedEvent`); the scored step is one of them
    events: tuple[SpeedEvent, ...] = ()
    #: the tick the scored step's window ends at (the next event's), None if it is the last event: its
    #: scores then run to the end of the run, as a single step's always have
    step_end_tick: int | None = None
    #: [scoring] recovery_band_rad_s: a load event's band, None for the settling band of its reference
    recovery_band_rad_s: float | None = None
    #: [scenario] strategies: what ``hil compare`` runs (every strategy when empty)
    strategies: tuple[str, ...] = ()

    def recovery_band(self, event: SpeedEvent) -> float:
        """A load event's recovery band (rad/s, half-width around the reference): ``[scoring]
        recovery_band_rad_s``, else the settling band of the held reference, ``settling_band`` x
        abs(reference) (0 for a reference of 0: the recovery is then undefined)."""
        if self.recovery_band_rad_s is not None:
            return self.recovery_band_rad_s
        return self.scoring.settling_band * abs(event.reference_to)


class SpeedLoopParser(TableParser):
    schema = SCHEMA
    plant_sections = PLANT_SECTIONS
    roles = FRAMES
    plant_fault_kinds = frozenset({"inertia_step", "load_step", "dc_bus_dip"})
    metric_units = METRIC_UNITS

    def scenario(self) -> Scenario:
        head, duration_s, period_s = self.head()
        preset, plant = self.drive(duration_s, period_s)
        periods = round(duration_s / period_s)
        reference = self.profile("reference", "initial_rad_s", "speed_rad_s", duration_s)
        self.check_against_the_frame(reference)
        load = self.profile("load", "initial_nm", "torque_nm", duration_s)
        controller = self.controller(plant, period_s)
        scored = self.scored_fields(head, reference, events_of(reference, load, period_s, periods, duration_s))
        return Scenario(
            **self.head_fields(KIND, head, duration_s, period_s, preset),
            initial_speed_rad_s=float(head.get("initial_speed_rad_s", 0.0)),
            plant=plant, reference=reference, load=load, controller=controller, **scored,
        )

    def scored_fields(self, head: dict[str, Any], reference: Profile, events: tuple[SpeedEvent, ...]
                      ) -> dict[str, Any]:
        """The :class:`Scenario` fields of what is scored: the reference step (``[scoring] step_time_s``), the
        step-response settings, the events and where the scored step's window ends (the next event), the
        recovery band, the paper's values (``[paper]``) and the strategies (``[scenario] strategies``)."""
        scoring_table = self.table("scoring")
        step_time_s, start, target = self.scored_step(reference, scoring_table)
        scoring = self.step_scoring(scoring_table)
        paper_table, paper_results = self.paper()
        scored = next((i for i, event in enumerate(events)
                       if event.kind == "reference" and event.time_s == step_time_s), None)
        return dict(
            step_time_s=step_time_s, step_start_rad_s=start, step_target_rad_s=target, scoring=scoring,
            final_value_is_target=scoring_table.get("final_value", "target") == "target",
            paper_table=paper_table, paper_results=paper_results, events=events,
            step_end_tick=events[scored].end_tick if scored is not None and scored + 1 < len(events) else None,
            recovery_band_rad_s=_optional(scoring_table.get("recovery_band_rad_s")),
            strategies=tuple(head.get("strategies", ())),
        )

    def drive(self, duration_s: float, period_s: float) -> tuple[str, DriveParameters]:
        """The ``[plant]`` preset's name and the drive's parameters (the preset with the table's overrides),
        their integration substeps within what a run of ``duration_s`` allows."""
        plant_table = self.table("plant")
        preset = plant_table.get("preset", "espina_table1")
        try:
            plant = DriveParameters.from_mapping(
                {k: v for k, v in plant_table.items() if k in PLANT_SECTIONS}, base=load_preset(preset)
            )
        except ValueError as err:
            raise self.fail("[plant]", str(err)) from err
        too_many = substeps_allowed(round(duration_s / period_s), plant.integration.substeps(period_s))
        if too_many:
            raise self.fail("[plant.integration] max_substep_s", f"{plant.integration.max_substep_s:g} s is {too_many}")
        return preset, plant

    def step_scoring(self, table: dict[str, Any]) -> StepScoreSettings:
        """The ``[scoring]`` table's step-response settings (rise limits, settling band and its basis)."""
        try:
            return StepScoreSettings(
                rise_time_limits=tuple(table.get("rise_time_limits", (0.1, 0.9))),
                settling_band=table.get("settling_band", 0.005),
                settling_band_basis=table.get("settling_band_basis", "final_value"),
            )
        except ValueError as err:
            raise self.fail("[scoring]", str(err)) from err

    def check_against_the_frame(self, reference: Profile) -> None:
        """Every reference value fits SpeedReference's SpeedRef (the codec would clip it silently, and
        the run be scored against a reference the controller never saw)."""
        low, high = Codec(resources.dbc_path()).bounds("SpeedReference", "SpeedRef")
        values = [("[reference] initial_rad_s", reference.initial)]
        values += [(f"[reference] steps[{i}] speed_rad_s", value) for i, (_, value) in enumerate(reference.steps)]
        for where, value in values:
            if not low <= value <= high:
                raise self.fail(where, f"{value:g} rad/s is beyond what SpeedReference's SpeedRef carries "
                                f"({low:.10g} to {high:.10g} rad/s)")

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


def _optional(value: Any) -> float | None:
    return None if value is None else float(value)
