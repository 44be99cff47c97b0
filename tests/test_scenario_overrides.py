"""Scenario keys set over the file's (``load_scenario(path, overrides)``, ``hil ... --set KEY=VALUE``): checked
exactly as the file is, recorded in the report, and passed on to a controller process the bench starts."""

from __future__ import annotations

import json
import math

import pytest

from harness.cli import main
from harness.errors import ScenarioError
from harness.kinds import load_scenario
from harness.schema import parse_setting, toml_value

from conftest import NETNS_RUN, SCENARIOS, run_hil, set_args, virtual_report


def test_an_override_sets_the_key_and_is_recorded():
    plain = load_scenario("espina_table2_1khz")
    scenario = load_scenario("espina_table2_1khz", {"controller.kp_nm_s_per_rad": 0.3, "faults": []})
    assert scenario.controller.gains.kp_nm_s_per_rad == 0.3 != plain.controller.gains.kp_nm_s_per_rad
    assert scenario.controller.gains.ki_nm_per_rad == plain.controller.gains.ki_nm_per_rad
    assert scenario.overrides == (("controller.kp_nm_s_per_rad", 0.3), ("faults", []))
    assert scenario.raw["controller"]["kp_nm_s_per_rad"] == 0.3          # the tables in force
    assert plain.raw["controller"]["kp_nm_s_per_rad"] == 0.2209            # the file's own untouched
    assert scenario.sha256 != plain.sha256
    assert scenario.sha256 == load_scenario("espina_table2_1khz", {"faults": [], "controller.kp_nm_s_per_rad": 0.3}).sha256


def test_an_overridden_key_is_checked_as_the_file_is(tmp_path):
    """The same one line as a file that has the key, but for the file's name."""
    variant = tmp_path / "espina_table2_1khz.toml"  # the bundled file with the key in it: this test's subject
    variant.write_text((SCENARIOS / "espina_table2_1khz.toml").read_text().replace(
        "kp_nm_s_per_rad = 0.2209\n", "kp_nm_s_per_rad = 0.2209\nkp = 0.3\n", 1))
    with pytest.raises(ScenarioError) as in_file:
        load_scenario(variant)
    with pytest.raises(ScenarioError) as overridden:
        load_scenario("espina_table2_1khz", {"controller.kp": 0.3})
    assert str(in_file.value).replace(str(variant), "FILE") == \
        str(overridden.value).replace(str(load_scenario("espina_table2_1khz").path), "FILE")
    with pytest.raises(ScenarioError, match=r"\[controller\] kp_nm_s_per_rad: expected a number > 0, got -1"):
        load_scenario("espina_table2_1khz", {"controller.kp_nm_s_per_rad": -1})


@pytest.mark.parametrize("key, wanted", [
    ("kp", "[kp]: unknown table"),
    ("controller..kp", "override 'controller..kp': expected a dotted key"),
    ("controller.kp_nm_s_per_rad.x", "controller.kp_nm_s_per_rad is a value (0.2209), not a table"),
    ("reference.steps.3.time_s", "reference.steps has entries 0 to 0, not '3'"),
    ("reference.steps.first.time_s", "reference.steps has entries 0 to 0, not 'first'"),
])
def test_an_override_that_names_no_place_is_one_line(key, wanted):
    with pytest.raises(ScenarioError) as caught:
        load_scenario("espina_table2_1khz", {key: 1})
    assert wanted in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("value", [0.3, -1e-300, 7, True, "a \"quoted\" name", [1.5, 2], {"time_s": 0.1, "x": [1]},
                                   math.inf, -math.inf])
def test_a_value_goes_to_a_process_as_toml_and_comes_back_the_same(value):
    key, parsed = parse_setting(f"controller.kp_nm_s_per_rad={toml_value(value)}")
    assert key == "controller.kp_nm_s_per_rad" and parsed == value and type(parsed) is type(value)


@pytest.mark.parametrize("text", ["controller.kp_nm_s_per_rad=abc", "=1", "controller.kp_nm_s_per_rad"])
def test_bad_set_text_is_one_line_exit_2(text, capsys):
    with pytest.raises(SystemExit) as caught:
        main(["run", "espina_table2_1khz", "--strategy", "conditioned", "--set", text, "--out", "/nonexistent/x"])
    err = capsys.readouterr().err.strip().splitlines()
    assert caught.value.code == 2 and err[-1].startswith("hil run: error: argument --set:")


@pytest.mark.multiprocess
def test_a_controller_process_gets_the_overrides(namespace, tmp_path):
    """Over udp_multicast the bench starts ``hil controller`` in its own process: with ``--set`` the scores are
    the in-process run's with the same overrides, bit for bit (the child loaded the same gains), and not the
    file's."""
    settings = {"controller.kp_nm_s_per_rad": 0.3, "scenario.duration_s": 0.1}
    path = load_scenario("espina_table2_1khz").path
    from harness.bench import run_scenario
    from harness.wire.bus import BusOptions

    inline = run_scenario(load_scenario(path, settings), ["conditioned"], tmp_path / "inline", BusOptions(), "auto",
                          progress=lambda _: None)["results"]["conditioned"]
    out = tmp_path / "udp"
    result = run_hil("run", str(path), "--strategy", "conditioned", *set_args(settings),
                     "-i", "udp_multicast", "--no-rrd", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["controller"] == "process" and report["scenario"]["overrides"] == settings
    udp = report["results"]["conditioned"]
    scores = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "peak_torque_nm")
    assert {k: udp[k] for k in scores} == {k: json.loads(json.dumps(inline[k])) for k in scores}
    plain = virtual_report(path, "conditioned", tmp_path / "plain")["results"]["conditioned"]
    assert plain["overshoot"] != udp["overshoot"]
