"""A mapping file onto an ECU's own DBC (harness/ecu): checked when loaded, one line per mistake; the bench's
own protocol written as a mapping runs lockstep bit for bit like the bench, and free-running applies the newest
command received before each tick."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from harness.bench import run_scenario
from harness.cli import main
from harness.ecu.mapping import MappingError, load_mapping
from harness.ecu.quantities import Motor, conversion
from harness.kinds import kind_of, load_scenario
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions

from ecu_record import check_free_running
from realtime_record import NO_WATCHDOG, check_drive_replay

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "examples" / "ecu" / "bench_protocol" / "mapping.toml"
TABLE1 = Motor(pole_pairs=4, torque_constant_nm_per_a=1.5 * 4 * 0.046)  # Espina et al., Table I


def load(path, scenario_name: str = "espina_table2_1khz"):
    scenario = load_scenario(scenario_name)
    kind = kind_of(scenario)
    return load_mapping(path, kind.ecu_roles, kind.ecu_motor(scenario), scenario.control_period_s)


def native_text() -> str:
    """The bench-protocol mapping's text, its DBC's path made absolute (a test writes it elsewhere)."""
    return NATIVE.read_text().replace('dbc = "../../../dbc/hil_bench.dbc"', f'dbc = "{ROOT / "dbc" / "hil_bench.dbc"}"')


def native_variant(tmp_path: Path, text: str) -> Path:
    """The bench-protocol mapping with ``text`` appended (a TOML key given twice is TOML's own error, so each
    test writes the tables it changes instead)."""
    path = tmp_path / "mapping.toml"
    path.write_text(native_text() + text)
    return path


# -- conversions --------------------------------------------------------------

@pytest.mark.parametrize("unit, family, si_of_one", [
    ("rev/s", "speed", 2 * math.pi),
    ("rpm", "speed", 2 * math.pi / 60),
    ("erpm", "speed", 2 * math.pi / 60 / 4),          # electrical rpm, 4 pole pairs
    ("deg", "position", math.pi / 180),
    ("mA", "current", 1e-3),
    ("A", "torque", 0.276),                           # k_t = 1.5 P lambda = 1.5 * 4 * 0.046 N.m/A
    ("mA", "torque", 0.276e-3),
])
def test_a_unit_converts_to_the_bench_si_unit(unit, family, si_of_one):
    convert = conversion(unit, family, TABLE1)
    assert convert.to_si(1.0) == pytest.approx(si_of_one, rel=1e-12)
    assert convert.from_si(convert.to_si(123.0)) == pytest.approx(123.0, rel=1e-12)


def test_a_unit_of_another_quantity_cannot_carry_a_role():
    with pytest.raises(ValueError, match="a speed unit .rev/s. cannot carry a torque"):
        conversion("rev/s", "torque", TABLE1)


def test_the_bundled_mapping_loads_with_its_roles():
    mapping = load(NATIVE)
    assert {b.key for b in mapping.bindings} == {"feedback.speed", "feedback.current", "feedback.current_d",
                                                 "reference.speed", "command.torque"}
    assert mapping.echo_of.key == "feedback.speed"
    assert mapping.heartbeat.message == "Command" and mapping.heartbeat.good == {1}  # ControllerState RUNNING


# -- mistakes: one line each ----------------------------------------------------

FIVE_MISTAKES = """
[command.torque]
message = "Command"
signal = "TorqueRef"
unit = "rev/s"

[heartbeat]
message = "Hearbeat"
signal = "ControllerState"
running = ["RUNNING"]

[enable]
send = [{ message = "BenchControl", values = { BenchCommand = 99 } }]
"""


def test_a_bad_mapping_file_gives_one_line_per_mistake(tmp_path, capsys):
    """Five mistakes (a signal that does not exist, a conversion that cannot apply, a message that does not exist,
    a value that does not fit its frame, a role left unbound): five lines, each naming the file and the key, and
    exit status 2."""
    text = native_text()
    text = text.replace('signal = "Speed"', 'signal = "Sped"')
    start, end = text.index("[reference.speed]"), text.index("[command.torque]")
    text = text[:start] + text[end:]                     # the speed reference left unbound
    for table in ("[command.torque]", "[heartbeat]", "[enable]", "[checksum.SpeedReference]"):  # FIVE_MISTAKES
        start = text.index(table)
        end = text.index("\n[", start + 1)
        text = text[:start] + text[end + 1:]
    path = tmp_path / "bad.toml"
    path.write_text(text + FIVE_MISTAKES)
    status = main(["run", "espina_table2_1khz", "--strategy", "conditioned", "--ecu", str(path),
                   "--out", str(tmp_path / "out")])
    lines = capsys.readouterr().err.strip().splitlines()
    print("\n".join(lines))
    assert status == 2
    assert len(lines) == 5, lines
    assert all(line.startswith(f"hil: error: {path}: [") for line in lines)
    expected = ["[feedback.speed] signal: Feedback has no signal 'Sped'; did you mean Speed?",
                "[command.torque] unit: Command.TorqueRef: a speed unit (rev/s) cannot carry a torque",
                "[heartbeat] message: hil_bench.dbc has no message 'Hearbeat'",
                "[enable] send[0] values.BenchCommand: 99 does not fit BenchControl.BenchCommand (it carries 0 to 15)",
                "[reference.speed]: missing: the loop needs this role bound"]
    for line, wanted in zip(sorted(lines), sorted(expected)):
        assert wanted in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, wanted", [
    ("[pid]\nkp = 1\n", "[pid]: unknown table"),
    ("[feedback.torque]\nmessage = 'Command'\nsignal = 'TorqueRef'\n", "[feedback.torque]: unknown role; [feedback] "
     "can bind: speed, position, current, current_d"),
    ("[checksum.Command]\nsignal = 'Crc'\nalgorithm = 'crc32'\n", None),  # TOML: a table defined twice
])
def test_each_mistake_names_its_key(tmp_path, text, wanted):
    path = native_variant(tmp_path, "\n" + text)
    with pytest.raises(MappingError) as caught:
        load(path)
    if wanted is not None:
        assert wanted in str(caught.value)
    assert all(line.startswith(str(path)) for line in caught.value.lines)


@pytest.mark.parametrize("old, new, wanted", [
    ('signal = "Id"', 'signal = "Iq"', "[feedback.current_d]: Feedback.Iq is [feedback.current]'s already"),
    ('counter = "Sequence"', 'counter = "Crc"', "[checksum.SpeedReference]: SpeedReference.Crc is "
                                                "[reference.speed] counter's already"),
    ('ignore = ["ControllerTelemetry"]', 'ignore = ["Command"]', "[ecu] ignore[0]: Command is [command.torque]'s: a "
                                                               "message the mapping uses is not ignored"),
    ('signal = "Speed"', 'signal = "Speed"\nunit = "rpm"\n#', "[feedback.speed] unit: rpm, but the DBC has "
                                                               "Feedback.Speed in rad/s"),
    ('algorithm = "e2e_bench"', 'algorithm = "e2e_bench"\ndata_id = 7', "[checksum.Feedback] data_id: e2e_bench "
                                                                       "covers the frame's own id"),
    ('running = ["RUNNING"]', 'running = []', "[heartbeat] running: missing"),
])
def test_a_signal_claimed_twice_and_other_mistakes_are_one_line(tmp_path, old, new, wanted):
    text = native_text()
    assert old in text
    path = tmp_path / "m.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(MappingError) as caught:
        load(path)
    assert len(caught.value.lines) == 1, caught.value.lines
    assert wanted in caught.value.lines[0]


def test_a_cycle_must_be_whole_control_periods(tmp_path):
    text = native_text()
    path = tmp_path / "m.toml"
    path.write_text(text.replace('counter = "Sequence"', 'counter = "Sequence"\ncycle_s = 0.0015'))
    with pytest.raises(MappingError, match=r"\[reference.speed\] cycle_s: 0.0015 s is not a whole number"):
        load(path)


def test_lockstep_needs_an_echo(tmp_path, capsys):
    text = native_text()
    path = tmp_path / "m.toml"
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("echo =")))
    status = main(["run", "espina_table2_1khz", "--strategy", "conditioned", "--ecu", str(path), "--mode", "lockstep",
                   "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1
    assert "lockstep needs a command that echoes the feedback's counter" in err[0]


# -- runs -----------------------------------------------------------------------

def test_the_bench_protocol_as_a_mapping_runs_lockstep_bit_for_bit(tmp_path):
    """The bench's own protocol written as a mapping (examples/ecu/bench_protocol), in lockstep: the same
    frames, the same controller, so the same trace as the bench's own lockstep run, to the last bit."""
    scenario = load_scenario("espina_table2_1khz")
    kind = kind_of(scenario)
    mapping = load_mapping(NATIVE, kind.ecu_roles, kind.ecu_motor(scenario), scenario.control_period_s)
    quiet = {"progress": lambda _: None}
    native = run_scenario(scenario, ["conditioned"], tmp_path / "native", BusOptions(), "auto", **quiet)
    mapped = run_scenario(scenario, ["conditioned"], tmp_path / "mapped", BusOptions(), "auto", ecu=mapping, **quiet)
    assert mapped["ecu"]["lockstep"] and mapped["results"]["conditioned"]["complete"]
    a = read_trace_csv(tmp_path / "native" / "trace_conditioned.csv")
    b = read_trace_csv(tmp_path / "mapped" / "trace_conditioned.csv")
    for column in ("speed_rad_s", "iq_a", "id_a", "torque_command_nm", "torque_applied_nm", "speed_ref_rad_s"):
        np.testing.assert_array_equal(a[column], b[column], err_msg=column)
    assert np.all(b["ecu_state"] == 1)  # RUNNING at every tick
    for score in ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "iae", "peak_torque_nm"):
        assert native["results"]["conditioned"][score] == mapped["results"]["conditioned"][score]


def test_free_running_applies_the_newest_command_before_each_tick(tmp_path):
    """Free-running (realtime) through the bench-protocol mapping, the reference controller in a thread:
    over [k, k+1) the plant applies the newest command that came before tick k's feedback (the trace files it
    under tick k - 1), else holds what it applied; the drive's state is the replay of what was applied.
    Holds at any load: how many commands came in time is the machine's business (so no watchdog)."""
    scenario = load_scenario("espina_table2_1khz", {"scenario.watchdog_periods": NO_WATCHDOG})
    kind = kind_of(scenario)
    mapping = load_mapping(NATIVE, kind.ecu_roles, kind.ecu_motor(scenario), scenario.control_period_s)
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", mode="realtime",
                          progress=lambda _: None, ecu=mapping)
    result = json.loads(json.dumps(report))["results"]["conditioned"]
    timing = result["timing"]
    print({k: timing[k] for k in ("missing_commands", "loop_latency_s", "overruns")})
    assert result["complete"] and result["fault"] is None
    assert timing["mode"] == "free_running" and "first command received after it" in timing["latency_definition"]
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    check_free_running(trace)
    # a period without a command (its row's command NaN) is missing; the last row's is never filed
    assert timing["missing_commands"] == int(np.isnan(trace["torque_command_nm"][:-1]).sum())
    check_drive_replay(scenario, trace)
    assert timing["ecu"]["commands"] > 0 and timing["ecu"]["state"] == "RUNNING (1)"
