"""Phase-current scenarios (Ghoshal and John): ``kind = "phase_current"`` or ``"open_loop"``.

* ``phase_current``: the controller closes the loop around the RL-load
  inverter of Section IV (``plant/rl_load.py``); ``[reference]`` is the
  balanced three-phase current reference.
* ``open_loop``: there is no plant. The bench drives the controller with a
  stimulus, the error ``e`` of the paper's Figs. 2-12 in the controller's own
  unit (volts, 1 pu = 5 V): it sends the stimulus, converted to amperes, as
  the current reference and zero measured currents, so the controller's
  error is the stimulus.

Validation is :mod:`harness.schema`'s: every problem is one line naming the
file, the key and what is allowed. ``scenarios/README.md`` lists the keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness import resources
from harness.controllers.current import STRATEGIES, PhaseControllerSettings, PhaseCurrentController, SignalScaling
from harness.controllers.current.arithmetic import FixedPointFormat
from harness.controllers.current.laws import LawGains
from harness.kinds.phase_current.layout import FRAMES
from harness.kinds.phase_current.scores import PHASE_METRIC_UNITS
from harness.schema import (COMMON_SCENARIO_KEYS, POSITIVE, Key, Profile, ScenarioHead, TableParser, choice, integer,
                            number, text)
from harness.wire.codec import Codec
from plant.presets import load_rl_preset
from plant.rl_load import RlLoadParameters

KINDS = ("phase_current", "open_loop")
WAVEFORMS = ("constant", "sine", "stepped_sine")
PHASE_SHIFTS_RAD = (0.0, -2 * math.pi / 3, 2 * math.pi / 3)  # a, b, c: a balanced set
REFERENCE_OMEGA_RAD_S = 314.0  # Section IV and Figs. 7-13: w = 314 rad/s
REFERENCE_CHUNK_TICKS = 1 << 14  # references are computed this many ticks at a time (a long run's memory)


def _strategy_list(value: Any) -> str | None:
    if isinstance(value, list) and value and all(v in STRATEGIES for v in value) and len(set(value)) == len(value):
        return None
    return "a non-empty list of distinct strategies from " + ", ".join(STRATEGIES)


def _frequency_list(value: Any) -> str | None:
    if isinstance(value, list) and value and all(number(0, low_open=True)(v) is None for v in value):
        return None
    return "a non-empty list of frequencies > 0 (rad/s)"


ANY = Key(lambda v: None)  # checked where it is read
SCHEMA: dict[str, dict[str, Key]] = {
    "scenario": {
        **COMMON_SCENARIO_KEYS,
        "kind": Key(choice(*KINDS), required=True),
        "strategies": Key(_strategy_list, required=True),
    },
    "plant": {"preset": Key(text)},
    "reference": {
        "amplitude_rms_a": Key(number(0), required=True),
        "omega_rad_s": Key(POSITIVE),
        "phase_rad": Key(number()),
        "steps": ANY,
    },
    "stimulus": {
        "waveform": Key(choice(*WAVEFORMS), required=True),
        "error_v": Key(number()),
        "amplitude_v": Key(number(0)),
        "omega_rad_s": Key(POSITIVE),
        "omegas_rad_s": Key(_frequency_list),
        "dwell_s": Key(POSITIVE),
        "steps": ANY,
    },
    "controller": {
        "kp": Key(number(0), required=True),
        "ki_per_s": Key(POSITIVE, required=True),
        "output_limit_v": Key(POSITIVE, required=True),
        "resonant_rad_s": Key(POSITIVE),
        "k_lim": Key(POSITIVE),
        "current_base_a": Key(POSITIVE),
        "voltage_base_v": Key(POSITIVE),
        "fixed_point": ANY,
    },
    "scoring": {
        "event_time_s": Key(number(0)),
        "window_cycles": Key(integer(1, 10000)),
        "harmonics": Key(integer(2, 200)),
        "analysis_end_s": Key(number(0, low_open=True)),
    },
    "paper": {"figure": Key(text), "shows": Key(text)},
}
FIXED_POINT_KEYS = ("word_bits", "one_pu_code", "one_pu_v", "coefficient_fraction_bits")


@dataclass(frozen=True)
class Waveform:
    """A balanced three-phase waveform (phase b lags a by 120 degrees, c leads it).

    ``amplitude`` is piecewise constant (a :class:`~harness.schema.Profile`).
    ``sine``: amplitude * sin(omega t + phase), a peak amplitude.
    ``constant``: the amplitude itself on every phase.
    ``stepped_sine``: a sine at each of ``omegas_rad_s`` in turn, ``dwell_s``
    each, the phase continuous at every change of frequency.
    """

    shape: str
    amplitude: Profile
    omega_rad_s: float = 0.0
    phase_rad: float = 0.0
    omegas_rad_s: tuple[float, ...] = ()
    dwell_s: float = 0.0

    def at_ticks(self, period_s: float, ticks: int, start: int = 0) -> np.ndarray:
        """Values at ticks start..ticks-1, one column per phase."""
        t_s = np.arange(start, ticks) * period_s
        amplitude = self.amplitude.at_ticks(period_s, ticks, start)
        if self.shape == "constant":
            return np.repeat(amplitude[:, None], 3, axis=1)
        angle = self.angle_rad(t_s)
        return np.column_stack([amplitude * np.sin(angle + shift) for shift in PHASE_SHIFTS_RAD])

    def angle_rad(self, t_s: np.ndarray) -> np.ndarray:
        """Phase a's sine argument at ``t_s``."""
        if self.shape == "sine":
            return self.omega_rad_s * t_s + self.phase_rad
        omega = self.omega_at(t_s)
        segment = np.minimum((t_s // self.dwell_s).astype(int), len(self.omegas_rad_s) - 1)
        starts = np.concatenate(([0.0], np.cumsum(np.asarray(self.omegas_rad_s[:-1]) * self.dwell_s)))
        return starts[segment] + omega * (t_s - segment * self.dwell_s) + self.phase_rad

    def omega_at(self, t_s: np.ndarray) -> np.ndarray:
        segment = np.minimum((np.asarray(t_s) // self.dwell_s).astype(int), len(self.omegas_rad_s) - 1)
        return np.asarray(self.omegas_rad_s)[segment]


@dataclass(frozen=True)
class PhaseScoring:
    """What a phase-current run is scored on (:mod:`harness.kinds.phase_current.scores`).

    ``event_time_s``: the error reversal or reference change after which the
    time to leave saturation is measured (none by default). The fundamental,
    its phase and the THD are taken over the last ``window_cycles`` whole
    cycles before ``analysis_end_s`` (the end of the run by default), with
    harmonics up to ``harmonics`` (40 by default, the range of the harmonic
    limits of IEC 61000-3-2; fewer if Nyquist comes first).
    """

    event_time_s: float | None = None
    window_cycles: int = 5
    harmonics: int = 40
    analysis_end_s: float | None = None


@dataclass(frozen=True)
class PhaseScenario(ScenarioHead):
    """A phase-current scenario, closed loop or open loop (Ghoshal & John)."""

    strategies: tuple[str, ...]
    load: RlLoadParameters | None           # None in open loop
    waveform: Waveform                       # the reference (A) or the stimulus (V)
    controller: PhaseControllerSettings
    scoring: PhaseScoring
    paper_figure: str
    paper_shows: str

    @property
    def open_loop(self) -> bool:
        return self.kind == "open_loop"

    def references_a(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Each tick's current reference per phase (ticks start..stop-1 x 3, to the end by default), in
        amperes, as the bench sends it."""
        stop = self.periods + 1 if stop is None else min(stop, self.periods + 1)
        values = self.waveform.at_ticks(self.control_period_s, stop, start)
        if self.open_loop:
            return self.controller.current_a(1.0) * values  # the stimulus is an error in volts
        return values * math.sqrt(2)  # rms -> peak


class PhaseParser(TableParser):
    schema = SCHEMA
    plant_sections = ("rl_load",)
    roles = FRAMES
    metric_units = PHASE_METRIC_UNITS

    def scenario(self) -> PhaseScenario:
        head, duration_s, period_s = self.head()
        kind = head["kind"]
        # an open loop has no plant to fault
        self.plant_fault_kinds = frozenset({"dc_bus_dip"}) if kind == "phase_current" else frozenset()
        load, preset = None, ""
        if kind == "phase_current":
            load, preset = self.plant()
            waveform = self.reference(duration_s)
            if "stimulus" in self.raw:
                raise self.fail("[stimulus]", "only open_loop scenarios have a stimulus; this one has a [reference]")
        else:
            for name in ("plant", "reference"):
                if name in self.raw:
                    raise self.fail(f"[{name}]", "an open_loop scenario has no plant and no reference: "
                                    "its [stimulus] drives the controller")
            waveform = self.stimulus(duration_s)
        controller = self.controller(period_s, load)
        scoring = self.table("scoring")
        for key in ("event_time_s", "analysis_end_s"):
            if scoring.get(key, 0.0) > duration_s:
                raise self.fail(f"[scoring] {key}",
                                f"must be within the run (<= {duration_s:g} s), got {scoring[key]!r}")
        paper = self.table("paper")
        scenario = PhaseScenario(
            **self.head_fields(kind, head, duration_s, period_s, preset),
            strategies=tuple(head["strategies"]), load=load, waveform=waveform, controller=controller,
            scoring=PhaseScoring(**scoring), paper_figure=paper.get("figure", ""), paper_shows=paper.get("shows", ""),
        )
        self.check_against_the_frames(scenario)
        return scenario

    def check_against_the_frames(self, scenario: PhaseScenario) -> None:
        """Everything the loop puts on the bus fits its frame (the codec would clip it silently),
        every frequency is below Nyquist, and every strategy can be built from these settings."""
        codec = Codec(resources.dbc_path())
        settings, period_s = scenario.controller, scenario.control_period_s
        nyquist_rad_s = math.pi / period_s
        waveform = scenario.waveform
        source = "[reference]" if scenario.kind == "phase_current" else "[stimulus]"
        frequencies = [("[controller] resonant_rad_s", settings.gains.resonant_rad_s),
                       (f"{source} omega_rad_s", waveform.omega_rad_s),
                       *((f"{source} omegas_rad_s", omega) for omega in waveform.omegas_rad_s)]
        for where, omega in frequencies:
            if omega >= nyquist_rad_s:
                raise self.fail(where, f"{omega:g} rad/s is not below the sampling's Nyquist frequency "
                                f"({nyquist_rad_s:.0f} rad/s at {period_s:g} s)")
        telemetry_v = codec.bounds("PhaseControllerTelemetry", "OutputA")[1]
        for strategy in scenario.strategies:
            try:
                controller = PhaseCurrentController(strategy, settings)
            except ValueError as err:
                raise self.fail("[controller]", f"{strategy}: {err}") from err
            word_v = controller.phases[0].arithmetic.max_volts
            if math.isfinite(word_v) and word_v > telemetry_v:
                raise self.fail("[controller.fixed_point]", f"{strategy}: a word holds +-{word_v:.6g} V, beyond "
                                f"PhaseControllerTelemetry's +-{telemetry_v:g} V")
        ticks, chunk = scenario.periods + 1, REFERENCE_CHUNK_TICKS
        with np.errstate(over="ignore"):  # a reference that overflows to inf is refused below
            reference_a = max(float(np.max(np.abs(scenario.references_a(start, start + chunk))))
                              for start in range(0, ticks, chunk))
        frame_a = codec.bounds("PhaseCurrentReference", "IaRef")[1]
        if reference_a > frame_a:
            where = "[reference] amplitude_rms_a" if scenario.kind == "phase_current" else "[stimulus]"
            raise self.fail(where, f"the reference reaches {reference_a:.4g} A, beyond PhaseCurrentReference's "
                            f"+-{frame_a:g} A (current_base_a = {settings.scaling.current_base_a:g} A is 1 pu)")
        command_v = settings.phase_voltage_v(settings.gains.output_limit_v)
        frame_v = codec.bounds("PhaseVoltageCommand", "Va")[1]
        if command_v > frame_v:
            raise self.fail("[controller] voltage_base_v", f"the output limit commands {command_v:.4g} V, beyond "
                            f"PhaseVoltageCommand's +-{frame_v:g} V")
        if scenario.load is not None:
            current_a = scenario.load.phase_voltage_limit_v / scenario.load.resistance_ohm
            if current_a > codec.bounds("PhaseCurrents", "Ia")[1]:
                raise self.fail("[plant]", f"the load can carry {current_a:.4g} A (Vdc / 2R), beyond PhaseCurrents' "
                                f"+-{codec.bounds('PhaseCurrents', 'Ia')[1]:g} A")

    def plant(self) -> tuple[RlLoadParameters, str]:
        table = self.table("plant")
        preset = table.get("preset", "ghoshal_rl_load")
        if not isinstance(table.get("rl_load", {}), dict):
            raise self.fail("[plant.rl_load]", "expected a table")
        try:
            return RlLoadParameters.from_mapping(table.get("rl_load", {}), base=load_rl_preset(preset)), preset
        except (ValueError, TypeError) as err:
            raise self.fail("[plant]", str(err)) from err

    def reference(self, duration_s: float) -> Waveform:
        if "reference" not in self.raw:
            raise self.fail("[reference]", "missing (a phase_current scenario needs its current reference)")
        table = self.table("reference")
        amplitude = self.profile("reference", "amplitude_rms_a", "amplitude_rms_a", duration_s, number(0))
        return Waveform("sine", amplitude, omega_rad_s=float(table.get("omega_rad_s", REFERENCE_OMEGA_RAD_S)),
                        phase_rad=float(table.get("phase_rad", 0.0)))

    def stimulus(self, duration_s: float) -> Waveform:
        if "stimulus" not in self.raw:
            raise self.fail("[stimulus]",
                            "missing (an open_loop scenario needs the stimulus that drives the controller)")
        table = self.table("stimulus")
        shape = table["waveform"]
        needs = {"constant": ("error_v",), "sine": ("amplitude_v", "omega_rad_s"),
                 "stepped_sine": ("amplitude_v", "omegas_rad_s", "dwell_s")}[shape]
        for key in set(SCHEMA["stimulus"]) - {"waveform", "steps", *needs}:
            if key in table:
                raise self.fail(f"[stimulus] {key}", f"not used by waveform {shape!r}, which takes {', '.join(needs)}")
        for key in needs:
            if key not in table:
                raise self.fail(f"[stimulus] {key}", f"missing (required by waveform {shape!r})")
        if shape == "stepped_sine":
            if "steps" in table:
                raise self.fail("[stimulus] steps", "a stepped_sine has no amplitude steps")
            omegas = tuple(float(w) for w in table["omegas_rad_s"])
            expected_s = len(omegas) * table["dwell_s"]
            if not math.isclose(expected_s, duration_s, rel_tol=1e-9):
                raise self.fail("[scenario] duration_s", f"must be len(omegas_rad_s) x dwell_s = {expected_s:g} s "
                                f"for this stepped_sine, got {duration_s:g} s")
            return Waveform(shape, Profile(float(table["amplitude_v"]), ()), omegas_rad_s=omegas,
                            dwell_s=float(table["dwell_s"]))
        value_key = needs[0]
        check = number() if shape == "constant" else number(0)
        return Waveform(shape, self.profile("stimulus", value_key, value_key, duration_s, check),
                        omega_rad_s=float(table.get("omega_rad_s", 0.0)))

    def controller(self, period_s: float, load: RlLoadParameters | None) -> PhaseControllerSettings:
        table = self.table("controller")
        fixed = table.get("fixed_point", {})
        where = "[controller.fixed_point]"
        if not isinstance(fixed, dict):
            raise self.fail(where, "expected a table")
        for key in fixed:
            if key not in FIXED_POINT_KEYS:
                raise self.fail(f"{where} {key}", f"unknown key; allowed: {', '.join(FIXED_POINT_KEYS)}")
        default_base_v = load.phase_voltage_limit_v if load else SignalScaling.voltage_base_v
        voltage_base_v = table.get("voltage_base_v", default_base_v)
        gains = {key: float(table[key]) for key in ("kp", "ki_per_s", "output_limit_v", "resonant_rad_s", "k_lim")
                 if key in table}
        try:
            return PhaseControllerSettings(
                gains=LawGains(**gains),
                period_s=period_s, fixed_point=FixedPointFormat(**fixed),
                scaling=SignalScaling(current_base_a=float(table.get("current_base_a", SignalScaling.current_base_a)),
                                      voltage_base_v=float(voltage_base_v)),
            )
        except ValueError as err:
            raise self.fail("[controller]", str(err)) from err


__all__ = ["KINDS", "PhaseParser", "PhaseScenario", "PhaseScoring", "Waveform"]
