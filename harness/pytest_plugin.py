"""The bench in your pytest suite: a ``hil_bench`` fixture, bus options on the command line, a marker for
tests that need a real bus, and the assertions of :mod:`harness.assertions`.

Installed with hil-bench (entry point ``pytest11``: ``hil_bench``), so nothing needs importing:

.. code-block:: python

    from harness.pytest_plugin import assert_step

    def test_table2(hil_bench):
        result = hil_bench.run("espina_table2_no_load", "tracking", overrides={"scenario.duration_s": 0.12})
        assert result.complete
        assert_step(result, overshoot_pct=2.0, paper_tolerance_pct={"rise_time_s": 2.0})

    @pytest.mark.hil_real_bus
    def test_on_the_bench_bus(hil_bench): ...

Options (group ``hil-bench``): ``--hil-interface``, ``--hil-channel``, ``--hil-bitrate``, ``--hil-fd``,
``--hil-config-context`` (the bus; what is not given comes from python-can's configuration, and with
nothing configured, python-can's ``virtual`` bus), ``--hil-mode`` (lockstep, realtime),
``--hil-controller`` (auto, inline, thread, process, external), ``--hil-no-rrd``, ``--hil-no-page``.

Every run the fixture makes records, with ``record_property`` (JUnit XML's ``<properties>``), each score as
``hil.<strategy>.<score>``, and ``hil.<strategy>.complete``, ``.passed``, ``.report`` (report.md's path) and
``.rrd`` (trace.rrd's path, when saved). A test marked ``hil_real_bus`` is skipped, with one line saying
what to give, when the bus resolves to python-can's ``virtual`` bus.

No autouse fixture, no output on import; the plugin's fixtures are ``hil_bench`` and ``hil_bench_options``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest

from harness.assertions import (Band, assert_ac, assert_step, assert_step_response, check_limits, paper_values,
                                step_info)

__all__ = ["Band", "HilBench", "HilOptions", "assert_ac", "assert_step", "assert_step_response", "check_limits",
           "paper_values", "step_info"]

MODES = ("lockstep", "realtime")
CONTROLLERS = ("auto", "inline", "thread", "process", "external")
REAL_BUS_SKIP = ("hil_real_bus: needs a real CAN bus and the bus resolves to python-can's virtual bus; give "
                 "--hil-interface/--hil-channel (e.g. --hil-interface socketcan --hil-channel vcan0) or set "
                 "interface and channel in python-can's configuration (~/.canrc, CAN_INTERFACE/CAN_CHANNEL)")
_OPTIONS_KEY = pytest.StashKey["HilOptions"]()


@dataclass(frozen=True)
class HilOptions:
    """The command line's bench options (None: not given, python-can's configuration or the bench decides)."""

    interface: str | None = None
    channel: str | None = None
    bitrate_bit_s: int | None = None
    fd: bool = False
    config_context: str | None = None
    mode: str | None = None
    controller: str = "auto"
    rrd: bool = True
    page: bool = True

    @classmethod
    def from_config(cls, config: pytest.Config) -> HilOptions:
        return cls(interface=config.getoption("hil_interface"), channel=config.getoption("hil_channel"),
                   bitrate_bit_s=config.getoption("hil_bitrate"), fd=config.getoption("hil_fd"),
                   config_context=config.getoption("hil_config_context"), mode=config.getoption("hil_mode"),
                   controller=config.getoption("hil_controller"), rrd=not config.getoption("hil_no_rrd"),
                   page=not config.getoption("hil_no_page"))

    def bus(self):
        """The bus options given (unresolved: each run resolves them, a virtual bus on a fresh channel)."""
        from harness.wire.bus import BusOptions

        return BusOptions(interface=self.interface, channel=self.channel, bitrate=self.bitrate_bit_s, fd=self.fd,
                          config_context=self.config_context)


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil-bench", "hil-bench: the bench's bus and runs (fixture hil_bench)")
    group.addoption("--hil-interface", default=None, metavar="NAME",
                    help="python-can interface (socketcan, pcan, ...); default: python-can's configuration, "
                         "else virtual")
    group.addoption("--hil-channel", default=None, metavar="CHANNEL", help="the interface's channel (vcan0, ...)")
    group.addoption("--hil-bitrate", default=None, type=int, metavar="BIT_S", help="bitrate in bit/s")
    group.addoption("--hil-fd", action="store_true", default=False, help="CAN FD")
    group.addoption("--hil-config-context", default=None, metavar="SECTION",
                    help="the section of python-can's configuration to read")
    group.addoption("--hil-mode", default=None, choices=MODES, help="lockstep (default) or realtime")
    group.addoption("--hil-controller", default="auto", choices=CONTROLLERS,
                    help="who answers on the bus (default auto)")
    group.addoption("--hil-no-rrd", action="store_true", default=False,
                    help="do not save the rerun recording (trace.rrd) with each run")
    group.addoption("--hil-no-page", action="store_true", default=False,
                    help="do not write report.html (its plots) with each run")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hil_real_bus: needs a real CAN bus (skipped on python-can's virtual bus)")
    config.stash[_OPTIONS_KEY] = HilOptions.from_config(config)


def _resolved_interface(config: pytest.Config) -> str:
    """The interface the command line's options resolve to (python-can's configuration filling the gaps);
    a user's mistake in them stops the session with one line."""
    from harness.errors import HilError

    try:
        return config.stash[_OPTIONS_KEY].bus().resolved().interface
    except HilError as err:
        raise pytest.UsageError(f"hil-bench: {err}") from None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked hil_real_bus are skipped, with one line saying what to give, on python-can's virtual bus."""
    marked = [item for item in items if item.get_closest_marker("hil_real_bus") is not None]
    if marked and _resolved_interface(config) == "virtual":
        for item in marked:
            item.add_marker(pytest.mark.skip(reason=REAL_BUS_SKIP))


def _one_line(call: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``call(*args, **kwargs)``; an InputError it raises (a user's mistake: a scenario key, a bus option, a
    law) fails the test with its one line (raised outside the ``except``: no chained exception in the report);
    a stop (Ctrl-C, SIGTERM: RunInterrupted, the run's data kept) ends the session, as Ctrl-C ends pytest's."""
    from harness.errors import InputError, RunInterrupted

    try:
        return call(*args, **kwargs)
    except RunInterrupted as err:
        stopped, mistake = str(err), None
    except InputError as err:
        stopped, mistake = None, str(err)
    if stopped is not None:
        pytest.exit(f"hil-bench: {stopped}", returncode=pytest.ExitCode.INTERRUPTED)
    pytest.fail(f"hil-bench: {mistake}", pytrace=False)


@dataclass(frozen=True)
class HilBench:
    """A :class:`harness.api.Bench` whose every run records its scores and files with ``record``
    (pytest's ``record_property``). ``run`` and ``compare`` are the Bench's; ``replace(**fields)`` another
    one with some of the Bench's fields changed (``hil_bench.replace(controller="external")``)."""

    bench: Any
    record: Callable[[str, object], None]

    def run(self, scenario, controller=None, **options: Any):
        """:meth:`harness.api.Bench.run`, recorded; a user's mistake (an InputError) fails the test, one line."""
        result = _one_line(self.bench.run, scenario, controller, **options)
        self._record(result)
        return result

    def compare(self, scenario, controllers: Sequence[Any] | None = None, **options: Any):
        """:meth:`harness.api.Bench.compare`, every run recorded; an InputError fails the test, one line."""
        report = _one_line(self.bench.compare, scenario, controllers, **options)
        for result in report.results.values():
            self._record(result)
        return report

    def replace(self, **fields: Any) -> HilBench:
        return HilBench(replace(self.bench, **fields), self.record)

    def __getattr__(self, name: str) -> Any:
        if name in ("bench", "record"):  # not set yet (copy, pickle)
            raise AttributeError(name)
        return getattr(self.bench, name)

    def _record(self, result) -> None:
        prefix = f"hil.{result.strategy}"
        for name, score in result.scores.items():
            self.record(f"{prefix}.{name}", float(score) if not math.isnan(score) else "undefined")
        self.record(f"{prefix}.complete", result.complete)
        self.record(f"{prefix}.passed", "none" if result.passed is None else result.passed)
        folder = Path(result.files["folder"])
        self.record(f"{prefix}.report", str(folder / "report.md"))
        if (folder / "report.html").exists():
            self.record(f"{prefix}.page", str(folder / "report.html"))
        if (folder / "trace.rrd").exists():
            self.record(f"{prefix}.rrd", str(folder / "trace.rrd"))
        for line in result.failed_criteria:
            self.record(f"{prefix}.failed_criterion", line)


@pytest.fixture
def hil_bench_options(pytestconfig: pytest.Config) -> HilOptions:
    """The command line's bench options (:class:`HilOptions`)."""
    return pytestconfig.stash[_OPTIONS_KEY]


@pytest.fixture
def hil_bench(hil_bench_options: HilOptions, tmp_path: Path, record_property) -> HilBench:
    """A Bench on the command line's bus, writing into the test's tmp_path; every run recorded in the JUnit
    XML (:class:`HilBench`)."""
    from harness.api import Bench

    bench = _one_line(Bench, tmp_path / "hil", bus=hil_bench_options.bus(), mode=hil_bench_options.mode,
                      controller=hil_bench_options.controller, rrd=hil_bench_options.rrd,
                      page=hil_bench_options.page)
    return HilBench(bench, record_property)
