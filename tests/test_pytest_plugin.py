"""The pytest plugin (harness.pytest_plugin) through pytest itself (``pytester``): the ``hil_bench`` fixture
on python-can's virtual bus, the JUnit XML's properties, the ``hil_real_bus`` marker's skip, and the
assertions of harness.assertions (their messages: the value, the band, the margin).

The plugin is loaded as an installed hil-bench loads it (its ``pytest11`` entry point) when that is
installed, else with ``-p harness.pytest_plugin`` (an editable install made before the entry point).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest

from harness.assertions import Band, assert_ac, assert_step_response, check_limits, step_info
from harness.analysis.step import StepScoreSettings

pytest_plugins = ["pytester"]

INSTALLED = any(ep.name == "hil_bench" for ep in entry_points(group="pytest11"))
PLUGIN = [] if INSTALLED else ["-p", "harness.pytest_plugin"]

HIL_TESTS = '''
import pytest
from harness.pytest_plugin import assert_step

OVERRIDES = {"scenario.duration_s": 0.12}

def test_run(hil_bench):
    result = hil_bench.run("espina_table2_no_load", "tracking", overrides=OVERRIDES)
    assert result.complete
    assert_step(result, rise_time_s=0.06, paper_tolerance_pct={"rise_time_s": 2.0, "peak_time_s": 2.0})

def test_fails(hil_bench):
    result = hil_bench.run("espina_table2_no_load", "tracking", overrides=OVERRIDES)
    print("MEASURED", repr(float(result.scores.overshoot_pct)), repr(float(result.paper.overshoot)))
    assert_step(result, overshoot_pct=1.0, rise_time_s=0.06, paper_tolerance_pct=2.0)

@pytest.mark.hil_real_bus
def test_real(hil_bench):
    raise AssertionError("ran on the virtual bus")
'''


def run_inner(pytester, source: str, *args: str):
    pytester.makepyfile(test_inner=source)
    return pytester.runpytest(*PLUGIN, "-p", "no:cacheprovider", "-o", "junit_family=xunit1", "-rs", *args)


def properties(xml_path, test_name: str) -> dict[str, str]:
    root = ET.parse(xml_path).getroot()
    case = next(case for case in root.iter("testcase") if case.get("name") == test_name)
    return {prop.get("name"): prop.get("value") for prop in case.iter("property")}


def test_fixture_junit_properties_marker_and_failure_message(pytester):
    xml_path = pytester.path / "junit.xml"
    result = run_inner(pytester, HIL_TESTS, f"--junitxml={xml_path}")
    result.assert_outcomes(passed=1, failed=1, skipped=1)
    output = result.stdout.str()

    # the skip: one line saying what to give
    skips = [line for line in output.splitlines() if line.startswith("SKIPPED")]
    assert len(skips) == 1 and "test_inner.py:" in skips[0]
    assert "--hil-interface/--hil-channel" in skips[0] and "python-can's configuration" in skips[0]

    # the failure: every failed check on a line of its own, as the criteria word them
    measured = re.search(r"MEASURED (\S+) (\S+)", output)
    overshoot_pct, paper_overshoot = float(measured[1]), float(measured[2])
    assert overshoot_pct > 1.0      # else the inner test could not fail as it must
    assert re.search(r"tracking's step \(.*\): \d+ of \d+ checks failed", output)
    assert f"overshoot_pct = {overshoot_pct:.6g} %, band <= 1 %: outside by {overshoot_pct - 1:.3g} %" in output
    assert re.search(rf"overshoot = [0-9.]+ rad/s, band \[[0-9.]+, [0-9.]+\] rad/s \({paper_overshoot:.6g} \+- "
                     rf"[0-9.]+\) \(around the paper's value\): outside by [0-9.]+ rad/s", output)
    assert "rise_time_s = " not in output.split("checks failed", 1)[1]   # it held: not listed

    # the properties: every score, complete, passed, report.md and trace.rrd
    props = properties(xml_path, "test_run")
    report_md, rrd = props["hil.tracking.report"], props["hil.tracking.rrd"]
    assert report_md.endswith("report.md") and rrd.endswith("trace.rrd")
    assert pytester.path.joinpath(report_md).exists() and pytester.path.joinpath(rrd).exists()
    import json
    from pathlib import Path

    report = json.loads((Path(report_md).parent / "report.json").read_text())["results"]["tracking"]
    for score in ("rise_time_s", "peak_time_s", "overshoot", "overshoot_pct", "settling_time_s", "iae"):
        assert float(props[f"hil.tracking.{score}"]) == report[score]
    assert props["hil.tracking.complete"] == "True" and props["hil.tracking.passed"] == "none"
    assert "hil.tracking.failed_criterion" not in props


def test_criteria_no_rrd_and_a_failed_criterion_recorded(pytester):
    source = '''
def test_criteria(hil_bench):
    result = hil_bench.run("espina_table2_no_load", "tracking", overrides={
        "scenario.duration_s": 0.12, "criteria": {"overshoot_pct": {"max": 1.0}, "rise_time_s": {"max": 0.06}}})
    assert result.passed is False
'''
    xml_path = pytester.path / "junit.xml"
    result = run_inner(pytester, source, f"--junitxml={xml_path}", "--hil-no-rrd")
    result.assert_outcomes(passed=1)
    props = properties(xml_path, "test_criteria")
    assert "hil.tracking.rrd" not in props and props["hil.tracking.passed"] == "False"
    assert re.fullmatch(r"overshoot_pct = [0-9.]+ %, band <= 1 %: outside by [0-9.]+ %",
                        props["hil.tracking.failed_criterion"])


def test_a_user_mistake_is_one_line(pytester):
    source = '''
def test_bad_interface(hil_bench):
    hil_bench.run("espina_table2_no_load", "tracking")
'''
    result = run_inner(pytester, source, "--hil-interface", "nosuchbus")
    result.assert_outcomes(failed=1)
    output = result.stdout.str()
    assert "hil-bench: unknown CAN interface 'nosuchbus'" in output
    # (not "Traceback": an inline run shares this process's stderr with multiprocessing's resource tracker)
    assert "BusOptionError" not in output and "harness/api.py" not in output and "wire/bus.py" not in output
    assert "During handling" not in output and output.count("unknown CAN interface 'nosuchbus'") == 1
    # a scenario key that does not exist: the same one line
    result = run_inner(pytester, '''
def test_bad_key(hil_bench):
    hil_bench.run("espina_table2_no_load", "tracking", overrides={"controller.kpp": 1})
''')
    result.assert_outcomes(failed=1)
    output = result.stdout.str()
    assert "hil-bench: " in output and "[controller] kpp: unknown key" in output
    assert "During handling" not in output and output.count("kpp: unknown key") == 1


def test_options_are_listed_and_the_fixture_is_the_plugins(pytester):
    result = pytester.runpytest(*PLUGIN, "--help")
    for option in ("--hil-interface", "--hil-channel", "--hil-bitrate", "--hil-fd", "--hil-config-context",
                   "--hil-mode", "--hil-controller", "--hil-no-rrd"):
        assert option in result.stdout.str()
    result = pytester.runpytest(*PLUGIN, "--fixtures")
    assert re.search(r"hil_bench -- .*harness/pytest_plugin\.py", result.stdout.str())
    result = pytester.runpytest(*PLUGIN, "--markers")
    assert "@pytest.mark.hil_real_bus" in result.stdout.str()


# --- the assertions on raw arrays: a closed form ------------------------------------------------------

TAU_S, DT_S, STEP_S = 0.01, 1e-4, 0.02
START, TARGET = 5.0, -3.0        # a non-zero start, a negative step


def first_order():
    """y = START + (TARGET - START)(1 - exp(-(t - STEP_S)/tau)) after the step, START before it."""
    t = np.arange(0.0, 0.2, DT_S)
    y = np.where(t < STEP_S, START, TARGET + (START - TARGET) * np.exp(-(t - STEP_S) / TAU_S))
    return t, y


#: The crossings are interpolated linearly between samples: for an exponential the interpolation moves a
#: crossing by at most dt^2 / (8 tau) (the curvature over the slope is 1/tau), two crossings by twice that.
CROSSING_TOLERANCE_S = DT_S ** 2 / (4 * TAU_S)
RISE_S = TAU_S * math.log(9)                             # 10 % to 90 %
SETTLE_S = TAU_S * math.log((START - TARGET) / (0.005 * abs(TARGET)))   # 0.5 % of the final value


def test_step_response_of_a_first_order_from_a_non_zero_start_negative_step():
    t, y = first_order()
    scores = assert_step_response(t, y, step_time_s=STEP_S, start_value=START, target_value=TARGET,
                                  final_value=TARGET, unit="rad/s",
                                  rise_time_s=Band.around(RISE_S, tolerance=CROSSING_TOLERANCE_S),
                                  settling_time_s=Band.around(SETTLE_S, tolerance=CROSSING_TOLERANCE_S),
                                  overshoot=0.0, steady_state_error=1e-6)
    assert scores.start_value == START and scores.overshoot == 0.0


def test_step_response_fails_where_it_must():
    t, y = first_order()
    off = 2 * CROSSING_TOLERANCE_S + 1e-6                 # outside the band by more than the interpolation
    with pytest.raises(AssertionError) as failed:
        assert_step_response(t, y, step_time_s=STEP_S, start_value=START, target_value=TARGET, final_value=TARGET,
                             rise_time_s=Band.around(RISE_S + off, tolerance=CROSSING_TOLERANCE_S),
                             settling_time_s=SETTLE_S - off, overshoot=0.0)
    lines = str(failed.value).splitlines()
    assert lines[0] == "the step response: 2 of 3 checks failed"
    assert lines[1].startswith("  rise_time_s = ") and "outside by" in lines[1] and "s, band [" in lines[1]
    assert lines[2].startswith("  settling_time_s = ") and f"band <= {SETTLE_S - off:.6g} s: outside by" in lines[2]


def test_an_undefined_score_fails_saying_so():
    t, y = first_order()
    cut = t < STEP_S + 3 * TAU_S          # never inside 0.5 %: no settling time
    with pytest.raises(AssertionError, match=r"settling_time_s = undefined, band <= 1 s: undefined, so outside "
                                             r"every band"):
        assert_step_response(t[cut], y[cut], step_time_s=STEP_S, start_value=START, target_value=TARGET,
                             final_value=TARGET, settling_time_s=1.0)
    assert math.isnan(step_info(t[cut], y[cut], step_time_s=STEP_S, start_value=START, target_value=TARGET,
                                final_value=TARGET, settings=StepScoreSettings()).settling_time_s)


def test_paper_tolerance_and_signed_limits():
    values = {"rise_time_s": 0.0505, "overshoot": 1.65, "steady_state_error": -0.02}
    paper = {"rise_time_s": 0.0503, "overshoot": 1.2, "peak_time_s": math.nan}
    outcomes = check_limits(values, {"steady_state_error": 0.05}, {"overshoot": "rad/s"}, paper=paper,
                            paper_tolerance_pct=2.0)
    assert [(o.score, o.passed) for o in outcomes] == [("steady_state_error", True), ("rise_time_s", True),
                                                      ("overshoot", False)]
    assert outcomes[2].why.startswith("overshoot = 1.65 rad/s, band [1.176, 1.224] rad/s (1.2 +- 0.024) "
                                      "(around the paper's value): outside by 0.426 rad/s")
    none = check_limits(values, {}, paper={"rise_time_s": math.nan}, paper_tolerance_pct=2.0, strategy="mine")
    assert len(none) == 1 and not none[0].passed and "the paper gives no value for 'mine'" in none[0].why


def test_a_stop_signal_ends_the_session_and_the_run_keeps_its_data(pytester):
    """SIGTERM (a CI job cancelled) in the middle of a run: the bench writes what the run has and the session
    ends there, as Ctrl-C ends pytest's (exit 2, interrupted); the next test does not run. The signal comes
    from the law itself at its tenth answer: an event, not a time."""
    pytester.makepyfile(test_inner='''
import os, signal

class SignalsItself:
    name = "signals"
    def __init__(self):
        self.answered = 0
    def reset(self, speed_ref_rad_s):
        pass
    def update(self, speed_ref_rad_s, speed_rad_s):
        self.answered += 1
        if self.answered == 10:
            os.kill(os.getpid(), signal.SIGTERM)
        return 0.0

def test_stopped(hil_bench):
    hil_bench.run("espina_table2_no_load", SignalsItself(), overrides={"scenario.duration_s": 1.0})

def test_never_run():
    raise AssertionError("the session went on after the stop")
''')
    result = pytester.runpytest_subprocess(*PLUGIN, "-p", "no:cacheprovider", "--hil-no-rrd")
    assert result.ret == pytest.ExitCode.INTERRUPTED, result.stdout.str()
    output = result.stdout.str()
    assert "hil-bench: interrupted; partial results in" in output and "the session went on" not in output
    folder = Path(re.search(r"partial results in (\S+) !", output)[1])
    assert folder.name == "espina_table2_no_load-signals"
    report = (folder / "report.json").read_text()
    assert '"stopped": "interrupted (signal SIGTERM)"' in report and (folder / "trace_signals.csv").exists()


def test_ac_tracking_of_a_closed_form_and_of_a_phase_current_run(tmp_path):
    """A sine 5 % short of its reference, lagging it by 0.1 rad, with a third harmonic of 0.5 A: amplitude
    error -5 %, phase error -5.7296 deg, THD 0.5/9.5 = 5.263 % exactly (a least-squares fit over five whole
    cycles of 200 samples: exact to rounding, 1e-9 relative). Then a Fig. 13 run (whole: its scores are
    fitted over its last cycles): the same numbers as its scores, and a band it misses fails with value,
    band and margin."""
    omega_rad_s = 2 * math.pi * 50
    t_s = np.arange(1000) * 1e-4
    reference = 10 * np.sin(omega_rad_s * t_s)
    y = 9.5 * np.sin(omega_rad_s * t_s - 0.1) + 0.5 * np.sin(3 * omega_rad_s * t_s)
    values = assert_ac(t_s, y, reference=reference, omega_rad_s=omega_rad_s, amplitude_error_pct=5.0001,
                       phase_error_deg=Band(-6, -5), thd_pct=5.3)
    assert values["amplitude_error_pct"] == pytest.approx(-5.0, rel=1e-9)
    assert values["phase_error_deg"] == pytest.approx(-math.degrees(0.1), rel=1e-9)
    assert values["thd_pct"] == pytest.approx(100 * 0.5 / 9.5, rel=1e-9)
    with pytest.raises(AssertionError) as failed:
        assert_ac(t_s, y, reference=reference, omega_rad_s=omega_rad_s, thd_pct=5.0)
    assert "thd_pct = 5.26316 %, band <= 5 %: outside by 0.263 %" in str(failed.value)

    from harness.api import Bench

    result = Bench(tmp_path, rrd=False).run("ghoshal_fig13_current_tracking", "pr_method2_float")
    scores = assert_ac(result, amplitude_error_pct=100.0, phase_error_deg=180.0, thd_pct=100.0)
    assert scores == {name: float(result.scores[name]) for name in ("amplitude_error_pct", "phase_error_deg",
                                                                    "current_thd_pct")}
    assert all(math.isfinite(value) for value in scores.values())
    with pytest.raises(AssertionError) as failed:
        assert_ac(result, thd_pct=Band(high=scores["current_thd_pct"] / 2))
    assert f"current_thd_pct = {scores['current_thd_pct']:.6g} %, band <= " in str(failed.value)
