"""Scenario files: the bundled ones load; bad ones, and bad values set over a bundled one's
(``load_scenario(name, overrides)``), fail with one line naming file, key and what is allowed."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest

from harness import resources
from harness.errors import ScenarioError
from harness.kinds import load_scenario
from harness.limits import MAX_PERIODS, MAX_SCENARIO_FILE_BYTES, MAX_SUBSTEPS_PER_PERIOD, MAX_SUBSTEPS_PER_RUN
from harness.schema import Profile
from plant.params import DriveParameters, IntegrationSettings
from plant.pmsm_drive import PmsmDrive

from conftest import SCENARIOS


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_bundled_scenarios_load(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    assert scenario.periods * scenario.control_period_s == pytest.approx(scenario.duration_s)


def test_bundled_scenario_by_name_and_paper_values():
    scenario = load_scenario("espina_table2_no_load")
    assert scenario.control_period_s == 1e-4
    assert scenario.controller.gains.kp_nm_s_per_rad == 0.393
    assert scenario.controller.gains.ki_nm_per_rad == 123.0
    assert scenario.step_start_rad_s == 0.0 and scenario.step_target_rad_s == 100.0
    assert scenario.paper_results["conditioned"]["rise_time_ms"] == 50.9   # Table II
    assert load_scenario("espina_table3_full_load").load.initial == 0.64  # Table III: rated torque


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"controller.kp_nm_s_per_rad": -1}, r"\[controller\] kp_nm_s_per_rad: expected a number > 0, got -1"),
        ({"controller.kp_nm_s_per_rad": "fast"}, r"\[controller\] kp_nm_s_per_rad: expected a number > 0, got 'fast'"),
        ({"scenario.command_delay_periods": 1.5}, r"command_delay_periods: expected an integer from 0 to 100"),
        ({"controller.prefilter": 1}, r"\[controller\] prefilter: expected true or false, got 1"),
        ({"scenario.control_period_s": 0}, r"control_period_s: expected a number >= 1e-06 and <= 0.065535"),
        ({"scenario.control_period_s": 1.5e-6}, r"control_period_s: must be a whole number of microseconds"),
        ({"scenario.duration_s": 0.00015}, r"duration_s: must be a whole number \(>= 2\) of control periods"),
        ({"scoring.rise_time_limits": [0.9, 0.1]}, r"rise_time_limits: expected a pair \[low, high\]"),
        ({"scoring.final_value": "mean"}, r"final_value: expected one of target, last_sample, got 'mean'"),
        ({"plant.preset": "nope"}, r"\[plant\]: unknown plant preset 'nope'; allowed: espina_table1"),
        ({"controller.tracking_gain": 2}, r"tracking_gain: expected a number > 0 and <= 1, got 2"),
        ({"reference.bogus_key": 1}, r"\[reference\] bogus_key: unknown key; allowed: initial_rad_s"),
        ({"reference.steps": [{"time_s": 0.0, "speed_rad_s": 100.0}, {"time_s": 0.0, "speed_rad_s": 50.0}]},
         r"\[reference\] steps\[1\] time_s: step times must increase"),
        ({"reference.steps": [{"time_s": 0.0, "speed": 100.0}]}, r"steps\[0\]: expected \{ time_s = \.\.\., speed_rad_s"),
        ({"plant.motor.inertia_kg_m2": -1}, r"\[plant\]: PmsmParameters.inertia_kg_m2 must be a finite number > 0"),
        ({"plant.motor.mass_kg": 1}, r"unknown key motor.mass_kg; allowed: "),
    ],
)
def test_invalid_scenarios_fail_with_one_line(overrides, message):
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario("espina_table2_no_load", overrides)
    text = str(info.value)
    assert text.startswith(str(resources.scenario_path("espina_table2_no_load"))) and "\n" not in text


def test_missing_required_key_and_table(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[scenario\] name_typo: unknown key; allowed: name, kind, description"):
        load_scenario("espina_table2_no_load", {"scenario.name": "x", "scenario.name_typo": 1})
    path = tmp_path / "espina_table2_no_load.toml"  # a key missing from the file: no override removes one
    path.write_text((SCENARIOS / "espina_table2_no_load.toml").read_text().replace("ki_nm_per_rad = 123.0\n", ""))
    with pytest.raises(ScenarioError, match=r"\[controller\] ki_nm_per_rad: missing \(required\)"):
        load_scenario(path)
    bare = tmp_path / "bare.toml"
    bare.write_text('[scenario]\nname = "bare"\nduration_s = 1.0\ncontrol_period_s = 0.001\n')
    with pytest.raises(ScenarioError, match=r"\[controller\]: missing \(required table\)"):
        load_scenario(bare)


def test_unreadable_inputs(tmp_path, monkeypatch):
    with pytest.raises(ScenarioError, match=f"^{tmp_path}/absent.toml: no such scenario file$"):
        load_scenario(tmp_path / "absent.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[scenario\nname = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(broken)
    broken.write_bytes(b'[scenario]\nname = "\xff"\n')
    with pytest.raises(ScenarioError, match="broken.toml: not valid TOML: 'utf-8' codec can't decode byte 0xff"):
        load_scenario(broken)
    with pytest.raises(ScenarioError, match=f"^{tmp_path}: a folder, not a scenario file$"):
        load_scenario(tmp_path)
    with pytest.raises(ScenarioError, match="^/dev/null: not a regular file"):  # a device, a FIFO: never read
        load_scenario("/dev/null")
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * (MAX_SCENARIO_FILE_BYTES // 10 + 1))
    with pytest.raises(ScenarioError, match=r"big.toml: 1,048,580 bytes, more than a scenario file may have \(1,048,576"):
        load_scenario(big)
    # Permissions: root reads a chmod 000 file, so the refusal the OS gives others is made here, for everyone.
    readable = SCENARIOS / "espina_table2_1khz.toml"

    def denied(path):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(Path, "read_bytes", denied)
    with pytest.raises(ScenarioError, match=f"^{readable}: cannot read the scenario file: Permission denied$"):
        load_scenario(readable)


def test_names_are_names_and_paths_are_paths(tmp_path, monkeypatch):
    """A name is looked up among the bundled scenarios only; a path has a slash or the .toml suffix."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "espina_table2_1khz").write_text("not a scenario")  # a name never reads the working folder
    assert load_scenario("espina_table2_1khz").path == resources.scenario_path("espina_table2_1khz")
    for name in ("..", "../scenarios/espina_table2_1khz", "../../x", "espina_table2_1khz/.."):
        with pytest.raises(ScenarioError, match="no such (bundled scenario|scenario file)"):
            load_scenario(name)
    with pytest.raises(ScenarioError, match="no such bundled scenario .*a scenario file is given by a path with a slash"):
        load_scenario("x")
    with pytest.raises(ScenarioError, match="espina_table2_1khz: not valid TOML"):  # ./NAME is the file NAME
        load_scenario("./espina_table2_1khz")
    (tmp_path / "mine.toml").write_text((SCENARIOS / "espina_table2_1khz.toml").read_text())
    assert load_scenario("mine.toml").path == Path("mine.toml")
    (tmp_path / "mine").write_text((SCENARIOS / "espina_table2_1khz.toml").read_text())
    assert load_scenario("./mine").path == tmp_path / "mine"  # kept a path for the controller process


def test_profile_steps_apply_from_the_first_tick_at_or_after_their_time():
    profile = Profile(initial=1.0, steps=((0.0003, 2.0), (0.00055, 3.0)))
    assert profile.at_ticks(1e-4, 8).tolist() == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 3.0, 3.0]


@pytest.mark.parametrize(
    ("bundled", "overrides", "message"),
    [
        ("ghoshal_fig2_pi_rollover", {"scenario.kind": "closed_loop"},
         r"\[scenario\] kind: expected one of speed_loop, phase_current, open_loop, foc, got 'closed_loop'"),
        ("ghoshal_fig2_pi_rollover", {"scenario.strategies": ["pi_fixed", "clamp"]},
         r"\[scenario\] strategies: expected a non-empty list of distinct strategies from pi_float"),
        ("ghoshal_fig2_pi_rollover", {"stimulus.waveform": "sine"},
         r"\[stimulus\] error_v: not used by waveform 'sine', which takes amplitude_v, omega_rad_s"),
        ("ghoshal_fig2_pi_rollover", {"controller.fixed_point.word_bits": 12},
         r"\[controller\]: fixed_point.one_pu_code 0x3fff does not fit a signed 12-bit word"),
        ("ghoshal_fig2_pi_rollover", {"controller.fixed_point.guard_bits": 2},
         r"\[controller.fixed_point\] guard_bits: unknown key; allowed: word_bits, one_pu_code"),
        ("ghoshal_fig2_pi_rollover", {"controller.output_limit_v": 0}, r"\[controller\] output_limit_v: expected a number > 0"),
        ("ghoshal_fig7_pr_frequency_response", {"stimulus.dwell_s": 0.3},
         r"\[scenario\] duration_s: must be len\(omegas_rad_s\) x dwell_s = 3.6 s for this stepped_sine, got 4.8 s"),
        ("ghoshal_fig13_current_tracking", {"plant.preset": "espina_table1"}, r"\[plant\]: .*not an RL-load preset"),
        ("ghoshal_fig13_current_tracking", {"plant.rl_load.inductance_h": -1},
         r"\[plant\]: rl_load.inductance_h must be a finite number > 0, got -1"),
        ("ghoshal_fig13_current_tracking", {"stimulus.waveform": "constant"},
         r"\[stimulus\]: only open_loop scenarios have a stimulus"),
        ("ghoshal_fig13_current_tracking", {"scenario.kind": "open_loop"},
         r"\[plant\]: an open_loop scenario has no plant and no reference"),
        # what the frames cannot carry, the sampling cannot represent, or the word cannot hold
        ("ghoshal_fig13_current_tracking", {"reference.amplitude_rms_a": 40.0},
         r"\[reference\] amplitude_rms_a: the reference reaches 56.57 A, beyond PhaseCurrentReference's \+-32.767 A"),
        ("ghoshal_fig13_current_tracking", {"plant.rl_load.dc_bus_v": 1000.0},
         r"\[controller\] voltage_base_v: the output limit commands 500 V, beyond PhaseVoltageCommand's \+-327.66 V"),
        ("ghoshal_fig13_current_tracking", {"plant.rl_load.resistance_ohm": 5.0},
         r"\[plant\]: the load can carry 60 A \(Vdc / 2R\), beyond PhaseCurrents' \+-32.767 A"),
        ("ghoshal_fig13_current_tracking", {"reference.omega_rad_s": 1e9},
         r"\[reference\] omega_rad_s: 1e\+09 rad/s is not below the sampling's Nyquist frequency \(31416 rad/s"),
        ("ghoshal_fig13_current_tracking", {"reference.steps": [{"time_s": 0.1, "amplitude_rms_a": -1.0}]},
         r"\[reference\] steps\[0\] amplitude_rms_a: expected a number >= 0, got -1.0"),
        ("ghoshal_fig13_current_tracking", {"plant.rl_load": 5}, r"\[plant.rl_load\]: expected a table"),
        ("ghoshal_fig13_current_tracking", {"scoring.event_time_s": 9.0},
         r"\[scoring\] event_time_s: must be within the run \(<= 0.4 s\), got 9.0"),
        ("ghoshal_fig2_pi_rollover", {"controller.output_limit_v": 12.0},
         r"\[controller\]: pi_fixed: output_limit_v 12 V does not fit the 16-bit word, which holds at most 10.0003 V"),
        ("ghoshal_fig2_pi_rollover", {"controller.kp": 1e308}, r"\[controller\]: pi_fixed: gain 1e\+308 does not fit a 32-bit"),
        ("ghoshal_fig2_pi_rollover", {"controller.fixed_point.word_bits": 100000000},
         r"\[controller\]: fixed_point.word_bits must be an integer from 4 to 32"),
        ("ghoshal_fig2_pi_rollover", {"controller.fixed_point.word_bits": 18},
         r"\[controller.fixed_point\]: pi_fixed: a word holds \+-40.0021 V, beyond PhaseControllerTelemetry's \+-32.767 V"),
    ],
)
def test_invalid_phase_scenarios_fail_with_one_line(bundled, overrides, message):
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(bundled, overrides)
    text = str(info.value)
    assert text.startswith(str(resources.scenario_path(bundled))) and "\n" not in text


def test_a_scenario_table_that_is_not_a_table(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("scenario = 3\n")
    with pytest.raises(ScenarioError, match=r"x.toml: \[scenario\]: expected a table$"):
        load_scenario(path)


def test_phase_scenarios_carry_the_papers_numbers():
    fig13 = load_scenario("ghoshal_fig13_current_tracking")
    assert (fig13.load.dc_bus_v, fig13.load.resistance_ohm, fig13.load.inductance_h) == (600.0, 35.0, 0.084)
    gains = fig13.controller.gains
    assert (gains.kp, gains.ki_per_s, gains.k_lim, gains.output_limit_v) == (1.0, 1000.0, 10.0, 5.0)
    assert fig13.controller.scaling.voltage_base_v == 300.0          # Vdc / 2 by default
    references = fig13.references_a()
    assert np.abs(references[:, 0]).max() == pytest.approx(4.0 * np.sqrt(2), rel=1e-4)   # 4 A rms
    np.testing.assert_allclose(references.sum(axis=1), 0.0, atol=1e-9)                      # a balanced set
    fig2 = load_scenario("ghoshal_fig2_pi_rollover")
    assert fig2.open_loop and fig2.controller.fixed_point.one_pu_code == 0x3FFF
    assert fig2.controller.error_v(fig2.references_a()[0, 0]) == pytest.approx(1.25)      # e = 1.25


def test_a_plant_preset_is_a_name_never_a_path():
    for preset in ("../../scenarios/espina_table2_1khz", "/etc/passwd", "espina_table1.toml"):
        with pytest.raises(ScenarioError, match=r"\[plant\]: unknown plant preset .*; allowed: espina_table1"):
            load_scenario("espina_table2_no_load", {"plant.preset": preset})
    with pytest.raises(ScenarioError, match=r"\[plant\]: unknown plant preset .*; allowed: espina_table1"):
        load_scenario("ghoshal_fig13_current_tracking", {"plant.preset": "../../plant/presets/ghoshal_rl_load"})


def test_a_speed_reference_beyond_its_frame_is_refused_with_the_dbcs_range():
    """20000 rad/s was sent as 8388.607 and scored against 20000. The range is the DBC's, read here with
    cantools itself."""
    signal = cantools.database.load_file(resources.dbc_path()).get_message_by_name("SpeedReference") \
        .get_signal_by_name("SpeedRef")
    low, high = signal.minimum, signal.maximum
    assert load_scenario("espina_table2_no_load", {"reference.steps": [{"time_s": 0.05, "speed_rad_s": high}]})
    for overrides, where in (({"reference.steps": [{"time_s": 0.05, "speed_rad_s": 20000.0}]}, "steps\\[0\\] speed_rad_s"),
                             ({"reference.initial_rad_s": low - 0.001}, "initial_rad_s")):
        with pytest.raises(ScenarioError, match=rf"\[reference\] {where}: .* rad/s is beyond what SpeedReference's "
                                                rf"SpeedRef carries \({low} to {high} rad/s\)$"):
            load_scenario("espina_table2_no_load", overrides)


def test_what_a_scenario_may_ask_for_is_limited_before_the_run():
    """3600 s of 1 us periods (3.6e9 ticks) and max_substep_s = 1e-300 (1e297 sub-steps a period, a hang)."""
    an_hour_of_microseconds = {"scenario.duration_s": 3600, "scenario.control_period_s": 1e-6}
    with pytest.raises(ScenarioError, match=rf"duration_s: 3600 s of 1e-06 s periods is 3,600,000,000 periods, more "
                                            rf"than the {MAX_PERIODS:,} a run may take"):
        load_scenario("espina_table2_1khz", an_hour_of_microseconds)
    with pytest.raises(ScenarioError, match="3,600,000,000 periods"):  # every kind
        load_scenario("ghoshal_fig2_pi_rollover", an_hour_of_microseconds)
    for substep, count in ((1e-300, "1e\\+297"), (5e-324, "inf")):
        with pytest.raises(ScenarioError, match=rf"\[plant.integration\] max_substep_s: .* s is {count} plant sub-steps a "
                                                rf"control period, more than the {MAX_SUBSTEPS_PER_PERIOD:,}"):
            load_scenario("espina_table2_1khz", {"plant.integration.max_substep_s": substep})
    # a whole run: an hour at 10 kHz with 100 sub-steps a period
    with pytest.raises(ScenarioError, match=rf"3.6e\+09 plant sub-steps in the run, more than the {MAX_SUBSTEPS_PER_RUN:,}"):
        load_scenario("espina_table2_no_load", {"scenario.duration_s": 3600, "plant.integration.max_substep_s": 1e-6})
    with pytest.raises(ScenarioError, match="kink_refinement must be at most 1000, got 100000000000"):
        load_scenario("espina_table2_1khz", {"plant.integration.kink_refinement": 100000000000})


@pytest.mark.parametrize("period_s", [1e-4, 1e-3, 1.5e-3, 65.535e-3])
@pytest.mark.parametrize("max_substep_s", [100e-6, 33e-6, 1e-3])
def test_the_limits_count_the_sub_steps_the_plant_takes(period_s, max_substep_s):
    """IntegrationSettings.substeps is what PmsmDrive.step does (its RK4 calls counted, no kink at rest)."""
    params = DriveParameters(integration=IntegrationSettings(max_substep_s=max_substep_s))
    drive = PmsmDrive(params)
    calls = []
    rk4 = drive._rk4
    drive._rk4 = lambda *args: calls.append(1) or rk4(*args)
    drive.step(0.0, 0.0, period_s)
    assert params.integration.substeps(period_s) == len(calls)
