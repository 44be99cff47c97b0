"""The bench from Python: load a scenario, run a strategy or your own controller, compare, get typed results.

.. code-block:: python

    from harness.api import Bench, load_scenario

    bench = Bench("out")                                   # python-can's virtual bus, lockstep
    scenario = load_scenario("espina_table2_no_load", {"controller.kp_nm_s_per_rad": 0.3})
    result = bench.run(scenario, "conditioned")
    assert result.complete and result.scores.overshoot_pct < 5.0
    speed_rad_s = result.trace["speed_rad_s"]              # numpy, one value per control tick
    report = bench.compare(scenario)                       # every strategy of the kind

This is the one module to import (``docs/api.md``); ``hil run``, ``hil compare``
and ``hil plant`` are a thin layer over it. Everything is as the CLI does it:
the same checks (each an :class:`~harness.errors.InputError`, one line), the
same files in the run's folder, the same report.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness import resources
from harness.analysis.step import StepScoreSettings
from harness.controllers.foc import FocOutput
from harness.controllers.interface import (FocLaw, PhaseCurrentLaw, PhaseOutput, SpeedLaw, check_law, check_picklable,
                                          law_label, load_law)
from harness.controllers.speed import PiOutput, PreFilter
from harness.criteria import Band, Criterion, Outcome, check_band
from harness.errors import HilError, InputError, LawError, RunInterrupted, ScenarioError
from harness.kinds import kind_of, load_scenario as _load_scenario
from harness.lifeline import stops_raised
from harness.results import Fault, Report, RunResult, Score, Scores, TraceColumns
from harness.schema import ScenarioHead
from harness.view.options import ViewerOptions
from harness.wire.bus import BusOptions

log = logging.getLogger(__name__)


def load_scenario(scenario: str | Path | ScenarioHead, overrides: Mapping[str, Any] | None = None) -> ScenarioHead:
    """A scenario by bundled name (``"espina_table2_no_load"``) or path, with ``overrides``: dotted keys set
    over the file's tables (``{"controller.kp_nm_s_per_rad": 0.3, "scenario.duration_s": 0.1}``), checked
    exactly as the file is (a ScenarioError, one line naming the file and key). A scenario already loaded
    is loaded again from its file with its overrides and these over them."""
    if isinstance(scenario, ScenarioHead):
        if not overrides:
            return scenario
        return _load_scenario(scenario.path, {**dict(scenario.overrides), **overrides})
    return _load_scenario(scenario, overrides)


@dataclass(frozen=True)
class Bench:
    """Where and how runs go: their output folder, the bus, the clock, who answers on the bus.

    ===============  =========================================================
    field            what (default)
    ===============  =========================================================
    out              a folder: each :meth:`run` or :meth:`compare` writes into a
                     new sub-folder of it named after the scenario (and the
                     strategy), unless given its own ``folder``
    bus              :class:`~harness.wire.bus.BusOptions`, or a mapping of
                     them (``{"interface": "socketcan", "channel": "vcan0"}``);
                     what is not given comes from python-can's configuration,
                     and with nothing configured, python-can's ``virtual`` bus
    mode             ``lockstep`` (deterministic) or ``realtime`` (wall clock);
                     with an ``ecu``, realtime unless its command echoes
    controller       who answers: ``auto`` (in this process on virtual, a child
                     process on any other bus), ``inline``, ``thread``,
                     ``process``, or ``external`` (someone else's: firmware,
                     an ECU)
    ecu              a mapping file onto an ECU's own protocol (``docs/ecu-mapping.md``)
    rrd              save the rerun recording (``trace.rrd``) with each run
    viewer           rerun viewer options instead (spawn, connect, serve)
    force            delete an earlier run's files in a given folder
    page             write report.html beside report.md, with its figures
                     (True; False saves about a second a compare)
    workers          how many processes run a compare's strategies at once
                     (None: the default, 1: in turn, in this process;
                     benchmarks/compare_pool.py): lockstep runs on the virtual bus with the
                     controller inline, no ECU, no live viewer; the same runs,
                     files and report as in turn, bit for bit
                     (:func:`harness.bench.pool_size`)
    ===============  =========================================================
    """

    out: Path = Path("out")
    bus: BusOptions | Mapping[str, Any] = field(default_factory=BusOptions)
    mode: str | None = None
    controller: str = "auto"
    ecu: Path | None = None
    rrd: bool = True
    viewer: ViewerOptions | None = None
    force: bool = False
    page: bool = True
    workers: int | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise InputError(f"workers: a whole number of at least 1, or None, not {self.workers!r}")
        object.__setattr__(self, "out", Path(self.out))
        if isinstance(self.bus, Mapping):
            object.__setattr__(self, "bus", _bus_options(self.bus))
        if self.ecu is not None:
            object.__setattr__(self, "ecu", Path(self.ecu))

    def run(self, scenario: str | Path | ScenarioHead, controller: str | Any = None, *,
            overrides: Mapping[str, Any] | None = None, label: str | None = None,
            folder: Path | None = None) -> RunResult:
        """One run: ``controller`` a reference strategy's name (``"conditioned"``), your own controller
        (an object with ``reset`` and ``update``, :mod:`harness.controllers.interface`; ``label`` names its
        run, else its ``name`` attribute or class), or None for an external controller (``controller="external"``)."""
        report = self.compare(scenario, [controller], overrides=overrides, labels={0: label} if label else None,
                              folder=folder)
        return next(iter(report.results.values()))

    def compare(self, scenario: str | Path | ScenarioHead, controllers: Sequence[str | Any] | None = None, *,
                overrides: Mapping[str, Any] | None = None, labels: Mapping[int, str] | None = None,
                folder: Path | None = None, on_report=None, watch=None) -> Report:
        """Runs, one report: ``controllers`` strategy names and your own controllers, mixed (every
        strategy of the scenario's kind by default, as ``hil compare``). ``labels``: a label by position for
        your controllers. A stop (Ctrl-C, SIGTERM) raises RunInterrupted once the partial report is written.
        ``on_report(report dict)``: called once it is written, before the bench waits for a live viewer;
        ``watch(label, ticks_done, ticks)``: a context manager each run's clock runs in (``hil``'s progress bar,
        :func:`harness.view.progress.progress_bar`)."""
        from harness.bench import check_strategies, default_strategies, run_scenario
        from harness.launch import resolve_mode
        from harness.limits import trace_disk_bytes
        from harness.out_folder import prepare

        scenario = load_scenario(scenario, overrides)
        kind = kind_of(scenario)
        options = self.bus.resolved()
        ecu = self._mapping(scenario, options) if self.ecu is not None else None
        mode = self.mode or ("realtime" if ecu is not None else "lockstep")
        external = self.controller == "external"
        if controllers is None:
            controllers = [None] if external else default_strategies(scenario)
        strategies, laws = _labelled(kind, controllers, labels or {}, external)
        if external:
            if len(strategies) != 1:
                raise InputError("an external controller is one run: compare starts each strategy's controller itself")
            if options.interface == "virtual":
                raise InputError("an external controller cannot reach a virtual bus, which lives inside this process; "
                                 "use -i socketcan, udp_multicast, pcan, ...")
        check_strategies(scenario, strategies, laws)
        controller_mode = resolve_mode(self.controller, options, mode)
        if controller_mode == "process":
            for law in laws.values():
                if law is not None:
                    check_picklable(law)
        _check_criteria_labels(scenario, strategies)
        log.debug("%s: %s, bus %s, controller %s, strategies %s", scenario.name, mode, options.describe(),
                  controller_mode, ", ".join(strategies))
        name = scenario.name if len(strategies) != 1 else f"{scenario.name}-{strategies[0]}"
        folder = Path(folder) if folder is not None else _new_folder(self.out, name)
        viewer = self.viewer or ViewerOptions(rrd_path=folder / "trace.rrd" if self.rrd else None)
        if viewer.rrd_path is not None and viewer.rrd_path != folder / "trace.rrd":  # a file of the user's choice
            _check_rrd(viewer.rrd_path, scenario.path)
        prepare(folder, self.force, trace_disk_bytes(scenario.periods + 1, len(kind.columns), len(strategies)))
        log.debug("%s: into %s", scenario.name, folder)
        with stops_raised():
            report = run_scenario(scenario, strategies, folder, options, self.controller, mode, viewer=viewer,
                                  on_report=on_report, ecu=ecu, laws=laws, watch=watch, page=self.page,
                                  workers=self.workers)
        return Report.from_report(scenario, report, folder)

    def _mapping(self, scenario: ScenarioHead, options: BusOptions):
        """The ECU's mapping file, checked against its DBC, the scenario's kind and period, and the bus."""
        from harness.ecu.mapping import load_mapping

        kind = kind_of(scenario)
        if kind.ecu_roles is None:
            raise InputError(f"--ecu: a {scenario.kind} loop has no roles an ECU's protocol can be mapped onto")
        mapping = load_mapping(self.ecu, kind.ecu_roles, kind.ecu_motor(scenario), scenario.control_period_s,
                               fd=options.fd)
        if self.controller != "external" and mapping.codec.path.read_bytes() != resources.dbc_path().read_bytes():
            raise InputError(f"--ecu {self.ecu}: a reference strategy speaks the bench's own protocol, and this "
                             f"mapping's DBC is {mapping.codec.path.name}: use hil plant, or --controller external")
        return mapping


def run(scenario: str | Path | ScenarioHead, controller: str | Any = None, *, out: Path = Path("out"),
        overrides: Mapping[str, Any] | None = None, **bench: Any) -> RunResult:
    """``Bench(out, **bench).run(scenario, controller, overrides=overrides)``."""
    return Bench(out, **bench).run(scenario, controller, overrides=overrides)


def compare(scenario: str | Path | ScenarioHead, controllers: Sequence[str | Any] | None = None, *,
            out: Path = Path("out"), overrides: Mapping[str, Any] | None = None, **bench: Any) -> Report:
    """``Bench(out, **bench).compare(scenario, controllers, overrides=overrides)``."""
    return Bench(out, **bench).compare(scenario, controllers, overrides=overrides)


def sweep(sweep_file: str | Path, out: str | Path, *, executor: str = "pool", workers: int | None = None,
          scheduler: str | None = None, force: bool = False):
    """``hil sweep SWEEP_FILE --out OUT``: every point of the sweep file, each strategy a lockstep run, on the
    local process pool (``workers`` processes, one per usable CPU by default) or the Dask cluster whose
    scheduler is at ``scheduler`` (``executor="dask"``); resumes from ``out``'s journal. Returns a
    :class:`harness.sweep.runner.SweepOutcome` (its ``rows`` are results.csv's; docs/sweeps.md)."""
    from harness.executors import make_executor
    from harness.sweep.runner import sweep as run_sweep
    from harness.sweep.spec import load_sweep

    return run_sweep(load_sweep(sweep_file), Path(out), make_executor(executor, workers, scheduler), force=force)


def _bus_options(options: Mapping[str, Any]) -> BusOptions:
    """BusOptions from a mapping of its fields; every other key is the interface's own keyword argument."""
    fields = set(BusOptions.__dataclass_fields__) - {"bus_kwargs"}
    given = {key: value for key, value in options.items() if key in fields}
    extra = {key: value for key, value in options.items() if key not in fields and key != "bus_kwargs"}
    return BusOptions(**given, bus_kwargs={**dict(options.get("bus_kwargs", {})), **extra})


def _labelled(kind, controllers: Sequence[str | Any | None], labels: Mapping[int, str],
              external: bool) -> tuple[list[str], dict[str, Any]]:
    """Each run's label, in order, and your controllers by label (None for an external controller's run
    labelled ``labels[i]``): a strategy is its name; a controller of yours is checked for its interface."""
    from harness.bench import EXTERNAL

    strategies: list[str] = []
    laws: dict[str, Any] = {}
    for i, controller in enumerate(controllers):
        label = labels.get(i)
        if controller is None:
            if not external:
                raise InputError("no controller given: a strategy's name, your own controller, or "
                                 "Bench(controller='external') for someone else's on the bus")
            name = EXTERNAL if label is None else law_label(None, label)
            if name != EXTERNAL:
                laws[name] = None
        elif isinstance(controller, str):
            if label is not None:
                raise InputError(f"label {label!r}: a reference strategy's run is labelled with its name "
                                 f"({controller!r})")
            name = controller
        else:
            if external:
                raise InputError("a controller of yours is run by the bench: not with controller='external'")
            check_law(controller, kind.law_interface)
            name = law_label(controller, label)
            laws[name] = controller
        strategies.append(name)
    return strategies, laws


def _check_criteria_labels(scenario: ScenarioHead, strategies: list[str]) -> None:
    """A warning for a [criteria.NAME] table that names neither a strategy of the kind nor a run of these
    (a typo would otherwise check nothing)."""
    known = set(kind_of(scenario).strategies) | set(strategies)
    for name in dict.fromkeys(c.strategy for c in scenario.criteria if c.strategy is not None):
        if name not in known:
            log.warning("%s: [criteria.%s]: no strategy of a %s loop and no run here is called %r: its "
                        "criteria check nothing", scenario.path, name, scenario.kind, name)


def _new_folder(out: Path, name: str) -> Path:
    """``out/name``, or ``out/name-2``, ``-3``, ... : the first that does not exist yet."""
    folder, n = out / name, 1
    while folder.exists():
        n += 1
        folder = out / f"{name}-{n}"
    return folder


def _check_rrd(path: Path, scenario_path: Path) -> None:
    """A recording's file (``.rrd``: never the DBC, a preset nor another file the run writes), and not the
    scenario either, whatever its name."""
    if path.suffix != ".rrd":
        raise InputError(f"--rrd {path}: expected a file name ending in .rrd (a rerun recording)")
    if path.is_dir():
        raise InputError(f"--rrd {path}: a folder, not a file")
    if path.exists() and path.samefile(scenario_path):
        raise InputError(f"--rrd {path}: the scenario file itself")
    if path.parent.exists() and not path.parent.is_dir():
        raise InputError(f"--rrd {path}: {path.parent} is not a folder")


__all__ = [
    "Band", "Bench", "BusOptions", "Criterion", "Fault", "FocLaw", "FocOutput", "HilError", "InputError", "LawError",
    "Outcome",
    "PhaseCurrentLaw", "PhaseOutput", "PiOutput", "PreFilter", "Report", "RunInterrupted", "RunResult", "ScenarioError",
    "Score", "Scores", "SpeedLaw", "StepScoreSettings", "TraceColumns", "ViewerOptions", "check_band",
    "compare", "load_law", "load_scenario", "run", "sweep",
]
