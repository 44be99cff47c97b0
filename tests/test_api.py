"""harness.api: typed results, your own controller in the loop, the CLI over it.

The independent references: report.json and the trace file read with the csv
module (the result is a view of them); the bench's own reference strategies,
which the example law re-implements (Espina et al. eq (13) with K_b = 1/T_t is
``tracking``; K_b = 0 is the PI with no anti-windup, ``none``); the paper's
Table II values the scenario carries.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import NETNS_RUN, run_against_hil_controller, run_hil, run_process, signal_mid_run
from examples.laws.back_calculation import BackCalculation, from_scenario
from harness.api import Bench, LawError, PhaseOutput, PiOutput, Score, load_scenario

SHORT = {"scenario.duration_s": 0.12}  # past the step's first peak (~55 ms) and its settling (~60 ms)


@pytest.fixture
def bench(tmp_path):
    return Bench(tmp_path, rrd=False)


def test_a_result_is_its_report_typed_and_its_trace_the_file(bench):
    result = bench.run("espina_table2_no_load", "conditioned", overrides=SHORT)
    report = json.loads((result.files["folder"] / "report.json").read_text())["results"]["conditioned"]
    assert result.complete and result.error is None and result.fault is None
    for name, score in result.scores.items():
        assert isinstance(score, Score) and score.unit == json.loads(
            (result.files["folder"] / "report.json").read_text())["units"][name]
        assert (float(score) == report[name]) if report[name] is not None else not score.defined
    assert result.scores.rise_time_s == result.scores["rise_time_s"] == report["rise_time_s"]
    with open(result.files["trace"], newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == len(result.trace["t_s"]) == round(0.12 / 1e-4) + 1
    for column in ("t_s", "speed_rad_s", "torque_command_nm", "integrator_nm"):
        assert np.array_equal(result.trace[column], np.array([float(row[column]) for row in rows]), equal_nan=True)
    assert np.allclose(result.trace.t_s, np.arange(len(rows)) * 1e-4, rtol=0, atol=1e-12)
    # the paper's Table II, in seconds and rad/s
    assert result.paper.rise_time_s == pytest.approx(50.9e-3) and result.paper.overshoot == pytest.approx(0.8)
    assert not result.paper.iae.defined  # the paper gives no IAE


def test_an_undefined_score_fails_every_comparison_instead_of_raising(bench):
    # 50 ms: the response is still rising (t_r ~ 51 ms with the 10-90 % limits: it never reaches 90 % here)
    result = bench.run("espina_table2_no_load", "conditioned", overrides={"scenario.duration_s": 0.03})
    settling = result.scores.settling_time_s
    assert not settling.defined and repr(settling) == "undefined" and settling.unit == "s"
    assert not (settling < 1.0) and not (settling > 0.0) and not (settling == settling)
    assert result.scores.iae.defined and result.scores.iae > 0


def test_your_law_scores_bit_for_bit_like_the_reference_strategy_it_reimplements(bench):
    scenario = load_scenario("espina_table2_no_load", SHORT)
    law = bench.run(scenario, from_scenario(scenario))  # K_b = 1 / T_t: eq (13), the `tracking` strategy
    reference = bench.run(scenario, "tracking")
    assert law.strategy == "back_calculation" and law.complete
    for column in ("speed_rad_s", "torque_command_nm", "integrator_nm", "unsaturated_output_nm", "saturated"):
        assert np.array_equal(law.trace[column], reference.trace[column]), column
    assert dict(law.scores) == dict(reference.scores)
    # K_b = 0: no feedback of the excess, the PI that winds up (`none`); the codec's quantum is far below
    # the difference between the two
    plain = bench.run(scenario, from_scenario(scenario, back_gain_per_s=0.0), label="no_back_calculation")
    none = bench.run(scenario, "none")
    assert np.array_equal(plain.trace["torque_command_nm"], none.trace["torque_command_nm"])
    assert plain.scores.overshoot > 5 * law.scores.overshoot  # windup: Table II's `none` row against tracking's


class ProportionalOnly:
    """A law that answers a float (no telemetry): u = Kp e, clipped."""

    name = "p_only"

    def __init__(self, kp: float, limit_nm: float) -> None:
        self.kp, self.limit_nm = kp, limit_nm

    def reset(self, speed_ref_rad_s: float) -> None:
        pass

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> float:
        return min(max(self.kp * (speed_ref_rad_s - speed_rad_s), -self.limit_nm), self.limit_nm)


def test_a_law_without_telemetry_leaves_its_columns_empty(bench):
    result = bench.run("espina_table2_no_load", ProportionalOnly(0.393, 1.6), overrides=SHORT)
    assert result.complete
    assert np.isnan(result.trace["integrator_nm"]).all() and not result.scores.saturated_time_s.defined
    # a P controller against a plant with viscous friction keeps a steady-state error: the bench measures it
    assert result.scores.steady_state_error > 0
    assert np.max(np.abs(result.trace["torque_command_nm"])) == pytest.approx(1.6, abs=1e-3)


class Broken:
    name = "broken"

    def reset(self, speed_ref_rad_s: float) -> None:
        pass

    def update(self, speed_ref_rad_s: float, speed_rad_s: float):
        return "lots"


def test_a_law_that_breaks_the_interface_is_one_line(bench):
    result = bench.run("espina_table2_no_load", Broken(), overrides={"scenario.duration_s": 0.01})
    assert not result.complete
    assert "the controller's update returned 'lots': expected a finite torque command in N.m" in result.error
    with pytest.raises(LawError, match="object is not a SpeedLaw: it has no reset or update method"):
        bench.run("espina_table2_no_load", object(), label="object", overrides={"scenario.duration_s": 0.01})
    with pytest.raises(LawError, match="label 'a b'"):
        bench.run("espina_table2_no_load", ProportionalOnly(1, 1), label="a b")
    with pytest.raises(Exception, match="may not be labelled 'tracking'"):
        bench.run("espina_table2_no_load", ProportionalOnly(1, 1), label="tracking")


def test_your_law_in_a_thread_in_realtime(bench):
    """Realtime on the virtual bus: the law runs in a thread beside the plant's clock. Timing is the
    machine's (2 busy cores): only what the bench guarantees is asserted."""
    scenario = load_scenario("espina_table2_1khz", {"scenario.duration_s": 0.2})
    result = Bench(bench.out, mode="realtime", rrd=False).run(scenario, from_scenario(scenario))
    assert result.complete and result.timing["mode"] == "realtime"
    assert result.timing["periods"] == 200 and math.isfinite(result.scores.iae)


@pytest.mark.multiprocess
def test_your_law_in_a_child_process_over_udp_scores_like_in_this_process(namespace, tmp_path):
    """Lockstep across processes is deterministic: the law, pickled into a controller process on
    udp_multicast, gives the trace it gives in this process."""
    script = tmp_path / "law_run.py"
    script.write_text(
        "import sys\n"
        "from harness.api import Bench, load_scenario\n"
        "from examples.laws.back_calculation import from_scenario\n"
        "if __name__ == '__main__':\n"
        "    scenario = load_scenario('espina_table2_no_load', {'scenario.duration_s': 0.05})\n"
        "    result = Bench(sys.argv[1], bus={'interface': 'udp_multicast'}, rrd=False).run(scenario, from_scenario(scenario))\n"
        "    print(result.files['trace'])\n")
    done = run_process([str(NETNS_RUN), sys.executable, str(script), str(tmp_path / "out")])
    assert done.returncode == 0, done.stderr
    trace = np.loadtxt(done.stdout.strip(), delimiter=",", skiprows=1)
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.05})
    here = Bench(tmp_path / "here", rrd=False).run(scenario, from_scenario(scenario))
    assert np.array_equal(trace, np.column_stack([here.trace[name] for name in here.trace]), equal_nan=True)
    assert (tmp_path / "out" / "espina_table2_no_load-back_calculation" / "controller_back_calculation.log").exists()


def test_hil_run_law_and_compare_with_laws(tmp_path):
    law = "examples.laws.back_calculation:from_scenario"
    result = run_hil("run", "espina_table2_no_load", "--law", law, "--set", "scenario.duration_s=0.06",
                     "--no-rrd", "--out", str(tmp_path / "run"))
    assert result.returncode == 0, result.stderr
    assert "back_calculation" in result.stdout
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert list(report["results"]) == ["back_calculation"] and report["complete"]
    compared = run_hil("compare", "espina_table2_no_load", "--law", law, "--set", "scenario.duration_s=0.03",
                       "--no-rrd", "--out", str(tmp_path / "compare"))
    assert compared.returncode == 0, compared.stderr
    report = json.loads((tmp_path / "compare" / "report.json").read_text())
    assert list(report["results"]) == ["none", "clamp", "dead_zone", "conditioned", "tracking", "tracking_gain",
                                       "back_calculation"]


def test_a_law_on_the_command_line_from_the_current_folder_and_its_mistakes(tmp_path):
    """``hil`` (the console script, no PYTHONPATH) imports MODULE from the folder it is run in; every bad
    factory is one line and exit 2."""
    (tmp_path / "mylaws.py").write_text(
        "class P:\n"
        "    def reset(self, speed_ref_rad_s):\n        pass\n"
        "    def update(self, speed_ref_rad_s, speed_rad_s):\n"
        "        return max(-1.6, min(1.6, 0.393 * (speed_ref_rad_s - speed_rad_s)))\n"
        "def make(scenario):\n    return P()\n"
        "nothing = 3\n"
        "def none(scenario):\n    return None\n")
    (tmp_path / "broken.py").write_text("def make(scenario:\n")
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    hil = str(Path(sys.executable).parent / "hil")

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([hil, *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)

    done = run("run", "espina_table2_no_load", "--law", "mylaws:make", "--set", "scenario.duration_s=0.01",
               "--no-rrd", "--out", "out")
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "out" / "report.json").read_text())["results"]["P"]["complete"]
    for spec, expected in (("mylaws:nothing", "--law mylaws:nothing: mylaws has no callable nothing"),
                           ("mylaws:none", "--law mylaws:none: none(scenario) returned None, not a controller"),
                           ("mylaws:absent", "--law mylaws:absent: mylaws has no absent"),
                           ("broken:make", "--law broken:make: cannot import broken: SyntaxError"),
                           ("os:getcwd", "--law os:getcwd: getcwd(scenario) failed"),
                           ("nowhere:x", "--law nowhere:x: cannot import nowhere: ModuleNotFoundError")):
        bad = run("run", "espina_table2_no_load", "--law", spec, "--out", "bad")
        lines = bad.stderr.strip().splitlines()
        assert bad.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"hil: error: {expected}"), bad.stderr


def test_criteria_fail_with_their_line_and_exit_6(tmp_path):
    criteria = "criteria={overshoot_pct={max=0.5}, conditioned={rise_time_s={paper=true, tolerance_pct=10}}}"
    result = run_hil("run", "espina_table2_no_load", "--strategy", "conditioned", "--set", "scenario.duration_s=0.12",
                     "--set", criteria, "--no-rrd", "--out", str(tmp_path))
    assert result.returncode == 6, result.stderr
    failed = [line for line in result.stderr.splitlines() if line.startswith("hil: error:")]
    assert len(failed) == 1 and failed[0].startswith(
        "hil: error: conditioned: criterion failed: overshoot_pct = 0.9"), result.stderr
    assert "band <= 0.5 %: outside by 0.4" in failed[0]
    assert "FAIL 1/2" in result.stdout
    report = json.loads((tmp_path / "report.json").read_text())
    outcomes = report["results"]["conditioned"]["criteria"]
    assert report["passed"] is False and [o["passed"] for o in outcomes] == [False, True]
    # Table II's t_r, 50.9 ms, +- 10 %
    assert outcomes[1]["low"] == pytest.approx(0.9 * 50.9e-3) and outcomes[1]["high"] == pytest.approx(1.1 * 50.9e-3)


def test_criteria_are_checked_for_each_strategy_and_an_undefined_score_fails(bench):
    criteria = {"settling_time_s": {"max": 1.0}, "none": {"rise_time_s": {"paper": True, "tolerance": 1.0}}}
    report = bench.compare("espina_table2_no_load", ["none", "conditioned"],
                           overrides={"scenario.duration_s": 0.03, "criteria": criteria})
    none, conditioned = report["none"], report["conditioned"]
    assert report.passed is False and none.passed is False and conditioned.passed is False
    assert len(none.criteria) == 2 and len(conditioned.criteria) == 1
    assert conditioned.failed_criteria == ["settling_time_s = undefined, band <= 1 s: undefined, so outside every band"]
    # Table II has no row for `none` in this scenario's [paper]: a band around it cannot be made
    assert none.failed_criteria[1] == "rise_time_s = undefined: no band (the paper gives no value for this strategy)"


@pytest.mark.parametrize(("criteria", "expected"), [
    ({"overshot": {"max": 1}}, "[criteria] overshot: unknown score (or a strategy's table of bands)"),
    ({"iae": {"max": 1, "target": 2}}, "[criteria] iae: give min/max, or a target"),
    ({"iae": {"target": 2}}, "[criteria] iae: a target (or paper = true) takes one of tolerance and tolerance_pct"),
    ({"iae": {"min": 2, "max": 1}}, "[criteria] iae: a band's low end 2 is above its high end 1"),
    ({"tracking": {"iae": {"maximum": 1}}}, "[criteria.tracking] iae maximum: unknown key; allowed: min, max"),
    ({"iae": {"max": "1"}}, "[criteria] iae max: expected a finite number, got '1'"),
    ({"iae": {"target": 0, "tolerance_pct": 5}}, "[criteria] iae tolerance_pct: a percentage of a zero target"),
])
def test_a_criterion_that_cannot_be_checked_is_one_line(criteria, expected):
    with pytest.raises(Exception) as raised:
        load_scenario("espina_table2_no_load", {"criteria": criteria})
    assert expected in str(raised.value) and "\n" not in str(raised.value)


def test_the_library_logs_and_hil_quiet_silences_it(bench, tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="harness"):
        bench.run("espina_table2_no_load", "clamp", overrides={"scenario.duration_s": 0.01})
    assert any(r.name == "harness.bench" and r.getMessage().endswith("clamp: running") for r in caplog.records)
    loud = run_hil("run", "espina_table2_no_load", "--strategy", "clamp", "--set", "scenario.duration_s=0.01",
                   "--no-rrd", "--out", str(tmp_path / "loud"))
    quiet = run_hil("-q", "run", "espina_table2_no_load", "--strategy", "clamp", "--set", "scenario.duration_s=0.01",
                    "--no-rrd", "--out", str(tmp_path / "quiet"))
    assert loud.returncode == quiet.returncode == 0
    assert "clamp: running" in loud.stderr and "running" not in quiet.stderr
    assert "clamp: running" not in loud.stdout  # progress is never on stdout
    assert quiet.stdout.splitlines()[0] == loud.stdout.splitlines()[0]  # the table is


def test_a_pi_output_law_defined_in_a_test_is_fine_in_process(bench):
    class Clamped(BackCalculation):
        name = "clamped_local"

    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01})
    settings = scenario.controller
    law = Clamped(settings.gains.kp_nm_s_per_rad, settings.gains.ki_nm_per_rad, 1.6, 1e-4, 0.0)
    result = bench.run(scenario, law)
    assert result.complete and isinstance(law.update(0.0, 0.0), PiOutput)


class PhaseAdapter:
    """A phase-current law of one's own that is the bench's reference PR (Method 2, floats) behind the
    interface: its answer with the telemetry (PhaseOutput) or, ``telemetry=False``, the voltages alone."""

    def __init__(self, settings, telemetry: bool = True) -> None:
        from harness.controllers.current import PhaseCurrentController

        self.reference = PhaseCurrentController("pr_method2_float", settings)
        self.telemetry = telemetry
        self.name = "adapter" if telemetry else "adapter_bare"

    def reset(self) -> None:
        self.reference.reset()

    def update(self, references_a, currents_a):
        outputs, commands_v = self.reference.update(references_a, currents_a)
        if not self.telemetry:
            return commands_v
        return PhaseOutput(tuple(commands_v), tuple(out.unsaturated_v for out in outputs),
                           tuple(out.saturated for out in outputs))


def test_your_phase_current_law_loses_nothing_through_the_node(bench):
    """Ghoshal and John's Fig. 13 loop (PR, Method 2, eqs (10)-(13)): the reference law behind the interface
    gives the reference strategy's trace to the last bit, telemetry included; without telemetry the same
    currents, and y (the telemetry's) left empty."""
    scenario = load_scenario("ghoshal_fig13_current_tracking", {"scenario.duration_s": 0.04})
    reference = bench.run(scenario, "pr_method2_float")
    law = bench.run(scenario, PhaseAdapter(scenario.controller))
    bare = bench.run(scenario, PhaseAdapter(scenario.controller, telemetry=False))
    assert reference.complete and law.complete and bare.complete
    for column in reference.trace:
        assert np.array_equal(law.trace[column], reference.trace[column], equal_nan=True), column
    assert np.array_equal(bare.trace["ia_a"], reference.trace["ia_a"])
    assert np.isnan(bare.trace["ya_v"]).all() and not np.isnan(reference.trace["ya_v"][1:]).any()


@pytest.mark.multiprocess
def test_hil_controller_serves_your_law_for_another_bench(namespace, tmp_path):
    """``hil controller --law`` on udp_multicast, the bench told ``--controller external``: the law's run
    scores as the reference strategy it re-implements does in this process (lockstep: the same frames)."""
    short = ["--set", "scenario.duration_s=0.05"]
    out = tmp_path / "external"
    result, report = run_against_hil_controller(
        out, "espina_table2_no_load", ["--law", "examples.laws.back_calculation:from_scenario", *short],
        ["run", "espina_table2_no_load", *short, "--controller", "external", "--no-rrd", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert "hil controller: back_calculation on udp_multicast" in (out / "controller.log").read_text()
    here = Bench(tmp_path / "here", rrd=False).run("espina_table2_no_load", "tracking",
                                                   overrides={"scenario.duration_s": 0.05})
    external = report["results"]["external"]
    assert {name: external[name] for name in here.scores} == json.loads(json.dumps(
        {name: here.raw[name] for name in here.scores}))


class DiesAtTick:
    """A law that raises once it has answered ``ticks`` feedback frames."""

    name = "dies"

    def __init__(self, ticks: int) -> None:
        self.ticks, self.answered = ticks, 0

    def reset(self, speed_ref_rad_s: float) -> None:
        self.answered = 0

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> float:
        self.answered += 1
        if self.answered > self.ticks:
            raise ZeroDivisionError("the law's own bug")
        return 1.0


def test_an_incomplete_run_fails_its_criteria_whatever_its_scores(bench):
    """Ten ticks of full torque, then the law's own exception: the run is incomplete, its data kept, and a
    criterion its few samples meet (an IAE below 1e6 rad) fails all the same."""
    result = bench.run("espina_table2_no_load", DiesAtTick(10),
                       overrides={"scenario.duration_s": 0.01, "criteria": {"iae": {"max": 1e6}}})
    assert not result.complete and "ZeroDivisionError" in result.error
    assert result.passed is False
    assert result.failed_criteria == ["the run did not go to its end: its scores are not the scenario's"]
    assert (result.files["folder"] / "error_dies.txt").exists() and result.files["trace"].exists()


def test_a_bad_telemetry_value_is_the_laws_error(bench):
    class NanTelemetry(ProportionalOnly):
        name = "nan_telemetry"

        def update(self, speed_ref_rad_s, speed_rad_s):
            return PiOutput(0.1, math.nan, 0.0, False)

    result = bench.run("espina_table2_no_load", NanTelemetry(1, 1), overrides={"scenario.duration_s": 0.01})
    assert not result.complete
    assert "a PiOutput's output, unsaturated_output and integrator must be finite numbers (N.m)" in result.error


def test_a_law_that_cannot_reach_a_controller_process_is_refused_before_the_run(tmp_path):
    """On any bus but virtual the law goes to a child process: a class the child cannot import (defined in
    __main__) is refused before anything opens (socketcan here is never opened: refused first)."""
    class InMain(ProportionalOnly):
        name = "in_main"

    InMain.__module__ = "__main__"
    with pytest.raises(LawError, match="InMain is defined in __main__, which a controller process cannot import"):
        Bench(tmp_path, bus={"interface": "socketcan", "channel": "vcan9"}, rrd=False).run(
            "espina_table2_no_load", InMain(1, 1))
    assert not any(tmp_path.iterdir())
    with pytest.raises(LawError, match="PhaseAdapterLike.reset does not take what a SpeedLaw's does"):
        Bench(tmp_path, rrd=False).run("espina_table2_no_load", PhaseAdapterLike())
    assert not any(tmp_path.iterdir())


class PhaseAdapterLike:
    name = "phase_law"

    def reset(self) -> None:
        pass

    def update(self, references_a, currents_a):
        return (0.0, 0.0, 0.0)


def test_a_criterion_for_a_name_nobody_has_is_warned_of(bench, caplog):
    with caplog.at_level(logging.WARNING, logger="harness"):
        bench.run("espina_table2_no_load", "clamp",
                  overrides={"scenario.duration_s": 0.01, "criteria": {"conditoned": {"iae": {"max": 1}}}})
    assert any("[criteria.conditoned]: no strategy of a speed_loop loop and no run here is called 'conditoned'"
               in record.getMessage() for record in caplog.records)


def test_an_external_controllers_run_takes_a_label_and_a_strategy_does_not(bench):
    with pytest.raises(Exception, match="a reference strategy's run is labelled with its name"):
        bench.run("espina_table2_no_load", "clamp", label="mine")
    with pytest.raises(Exception, match="an external controller cannot reach a virtual bus"):
        Bench(bench.out, controller="external", rrd=False).run("espina_table2_no_load", None, label="firmware")


LIBRARY_RUN = """
import logging, sys
from harness.api import Bench, RunInterrupted

if __name__ == "__main__":
    logging.basicConfig(format="%(message)s", level=logging.INFO)
    try:
        Bench(sys.argv[1], rrd=False).run("espina_table2_no_load", "conditioned",
                                          overrides={"scenario.duration_s": 3.0}, folder=sys.argv[1])
    except RunInterrupted as err:
        print(f"interrupted: {err}", file=sys.stderr)
        sys.exit(7)
"""


def test_sigterm_stops_a_library_run_as_ctrl_c_does_and_keeps_its_data(tmp_path):
    """A script (a CI job) using harness.api, stopped with SIGTERM mid-run (after its "running" line, an
    event): RunInterrupted, the frame log, the trace so far and a report marked incomplete, naming the signal."""
    script = tmp_path / "run.py"
    script.write_text(LIBRARY_RUN)
    out = tmp_path / "out"
    status, stderr = signal_mid_run([sys.executable, str(script), str(out)], signal.SIGTERM,
                                    "espina_table2_no_load / conditioned: running")
    assert status == 7, stderr
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and report["stopped"] == "interrupted (signal SIGTERM)"
    rows = (out / "trace_conditioned.csv").read_text().splitlines()  # the ticks run before the signal (any)
    assert rows[0].startswith("t_s,speed_ref_rad_s") and len(rows) < 30002
    assert (out / "frames_conditioned.blf").exists()


def test_an_unguarded_script_is_told_why_the_bench_cannot_start(tmp_path):
    """multiprocessing's spawn imports a script again in the bench's writer process: one without
    ``if __name__ == "__main__"`` would start the bench again there; the error says what to do."""
    script = tmp_path / "unguarded.py"
    script.write_text("from harness.api import Bench\n"
                      f"Bench({str(tmp_path / 'out')!r}, rrd=False).run('espina_table2_no_load', 'clamp', "
                      "overrides={'scenario.duration_s': 0.01})\n")
    done = run_process([sys.executable, str(script)])
    assert done.returncode != 0
    assert "a script that runs the bench must guard its top level with if __name__ == '__main__'" in done.stderr
