"""A stand-in ECU's free-running run read back from what it recorded, and checked against the native reference.

A run of ``hil plant SCENARIO --ecu examples/ecu/<name>/mapping.toml`` against ``examples/ecu/<name>/stand_in.py``
leaves three records, read here independently of the bench's codec and clock:

* the frame log (python-can's ``can.LogReader`` on the BLF; each frame decoded with the ECU's DBC through
  cantools): the bench's feedback frames and the ECU's commands in the order the bench sent and received
  them. The run's feedback frames are the last ``ticks`` of them (the warm-up's come before);
* the ECU's own log (``--log``): one row per tick of its timer, the speed and reference it used, the torque
  its law computed and the raw value it sent;
* the trace: the plant's state at each tick and what it applied over each period.

:func:`check_against_its_log` ties them together exactly: the ECU's n-th command is the bench's n-th, to
the bit; the speed it used is the one a feedback frame carried (which tells which tick it was); the bench's
reference law (``harness.controllers.speed``, the ``conditioned`` strategy behind eq (10)'s pre-filter) fed
the ECU's inputs gives its outputs, to the bit. :func:`law_under_the_same_timing` then closes the loop offline:
the native reference against the same plant with the run's own timing (each command computed from the tick
the ECU computed it from, applied at the tick the bench applied it), every quantity carried as a DBC carries
it. On the ECU's DBC (:func:`ecu_quanta`: encoded and decoded by cantools, in the units its README gives)
it is the ECU's run: :func:`check_the_replay` compares what the ECU read, what the plant applied and the
speed, tick by tick. That holds at any load: how many commands came in time is the machine's business, and
the replay takes it from the run. On the bench's own DBC (:data:`NATIVE_QUANTA`) it is what the native
reference would have scored under that timing: printed beside, what the ECU's DBC costs.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

from harness.analysis.step import score_step
from harness.controllers.speed import SpeedLoopController
from harness.record.trace import read_trace_csv
from plant.pmsm_drive import PmsmDrive

ROOT = Path(__file__).resolve().parents[1]
ECU_EXAMPLES = ROOT / "examples" / "ecu"
STEP_SCORES = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s")


@dataclass(frozen=True)
class EcuCase:
    """One stand-in ECU, as its DBC and its README describe it (independently of its mapping file)."""

    name: str                      # its folder under examples/ecu
    node_id: int
    node_id_shift: int
    speed: tuple[str, str]         # the feedback message and signal the ECU's law reads
    reference: tuple[str, str]     # the speed reference's message and signal (in the speed signal's unit)
    command: tuple[str, str]       # the command message and signal
    speed_unit_rad_s: float        # one unit of the speed signal, in rad/s
    command_unit_nm: float         # one unit of the command signal's physical value, in N.m

    @property
    def folder(self) -> Path:
        return ECU_EXAMPLES / self.name

    @property
    def dbc(self) -> Path:
        return self.folder / f"{self.name}.dbc"

    def stand_in_args(self, log: Path) -> list[str]:
        # a feedback timeout longer than any pause of a busy machine: its own test is tests/test_ecu_stand_ins.py
        return [str(self.folder / "stand_in.py"), "--log", str(log), "--feedback-timeout-s", "30"]


POLE_PAIRS, FLUX_WB = 4, 0.046  # Espina et al. Table I (plant/presets/espina_table1.toml)
KT_NM_PER_A = 1.5 * POLE_PAIRS * FLUX_WB

ODRIVE = EcuCase("odrive_style", 1, 5, ("Get_Encoder_Estimates", "Vel_Estimate"), ("Set_Input_Vel", "Input_Vel"),
                 ("Set_Input_Torque", "Input_Torque"), speed_unit_rad_s=2 * math.pi, command_unit_nm=1.0)
VESC = EcuCase("vesc_style", 0x2A, 0, ("STATUS", "Erpm"), ("SET_RPM", "Rpm"), ("SET_CURRENT", "Current"),
               speed_unit_rad_s=2 * math.pi / 60 / POLE_PAIRS, command_unit_nm=KT_NM_PER_A)


@dataclass
class EcuRun:
    trace: dict[str, np.ndarray]
    feedback_speed: np.ndarray     # the speed each run tick's feedback frame carried (the signal's physical value)
    commands: list[tuple[int, float, int]]  # (the run tick during which it came, -1 before; its value; raw)
    log: list[dict[str, float]]    # the ECU's own rows


def read_ecu_run(out: Path, name: str, case: EcuCase, ecu_log: Path) -> EcuRun:
    trace = read_trace_csv(out / f"trace_{name}.csv")
    db = cantools.database.load_file(case.dbc)
    speed_message = db.get_message_by_name(case.speed[0])
    command_message = db.get_message_by_name(case.command[0])
    speed_id = speed_message.frame_id | (case.node_id << case.node_id_shift)
    command_id = command_message.frame_id | (case.node_id << case.node_id_shift)
    speeds, commands, feedback_sent = [], [], 0
    with can.LogReader(out / f"frames_{name}.blf") as reader:
        for msg in reader:
            if msg.arbitration_id == speed_id:
                speeds.append(speed_message.decode(bytes(msg.data), decode_choices=False)[case.speed[1]])
                feedback_sent += 1
            elif msg.arbitration_id == command_id:
                value = command_message.decode(bytes(msg.data), decode_choices=False)[case.command[1]]
                raw = command_message.decode(bytes(msg.data), decode_choices=False, scaling=False)[case.command[1]]
                commands.append((feedback_sent, value, raw))
    ticks = len(trace["t_s"])
    assert len(speeds) >= ticks, f"{len(speeds)} feedback frames for {ticks} ticks"
    warm_up = len(speeds) - ticks
    commands = [(sent - warm_up - 1, value, raw) for sent, value, raw in commands]
    with ecu_log.open() as file:
        log = [{key: float(value) for key, value in row.items()} for row in csv.DictReader(file)]
    return EcuRun(trace, np.asarray(speeds[warm_up:]), commands, log)


def check_against_its_log(run: EcuRun, case: EcuCase) -> list[int]:
    """The exact ties between the three records; returns, for each command of the ECU that the bench received,
    the run tick whose feedback it was computed from (-1: a warm-up frame's)."""
    # the bench received the ECU's commands in the order they were sent, none changed: row n is frame n (a
    # last frame may be the disable's zero, which its law did not compute; the last rows may have gone
    # after the bench stopped logging)
    shared = min(len(run.log), len(run.commands))
    # the ECU was in the loop: a command it computed came in time to be applied (how many did is the machine's)
    assert any(0 <= run.commands[n][0] < len(run.trace["t_s"]) - 1 for n in range(shared)), \
        f"none of the ECU's {shared} commands came during the run"
    assert len(run.commands) - shared <= 1
    for n in range(shared):
        assert run.commands[n][2] == run.log[n]["sent_value"] or run.commands[n][1] == run.log[n]["sent_value"], n
    # each speed the ECU used is what a feedback frame sent before its command carried: the newest such tick
    used_tick = []
    for n in range(shared):
        received_in = run.commands[n][0]
        used = run.log[n]["speed_rad_s"]
        tick = next((t for t in range(received_in, -1, -1)
                     if math.isclose(run.feedback_speed[t] * case.speed_unit_rad_s, used, rel_tol=1e-12,
                                     abs_tol=1e-12)), None)
        if tick is None:  # the warm-up's feedback (the initial state) is the only other frame it can have read
            assert used == 0.0 or received_in < 0, (n, used)
            tick = -1
        used_tick.append(tick)
    return used_tick


def bench_law_gives_its_commands(run: EcuRun, scenario) -> None:
    """The bench's own conditioned controller, reset at the initial reference and fed the ECU's inputs in order,
    gives the ECU's torques to the bit (the stand-in's law is the native reference's)."""
    law = SpeedLoopController.from_settings("conditioned", scenario.controller)
    law.reset(scenario.reference.initial)
    for n, row in enumerate(run.log):
        assert law.update(row["speed_ref_rad_s"], row["speed_rad_s"]).output == row["torque_nm"], n


@dataclass(frozen=True)
class Quanta:
    """What a DBC carries of each of the law's quantities: an SI value in, the SI value its receiver reads out."""

    speed: Callable[[float], float]      # the feedback the law reads
    reference: Callable[[float], float]  # the speed reference the law reads
    torque: Callable[[float], float]     # the law's torque as the plant applies it


def _rounded(quantum: float) -> Callable[[float], float]:
    return lambda value: round(value / quantum) * quantum


#: The bench's own DBC (dbc/hil_bench.dbc): Feedback.Speed and SpeedReference.SpeedRef in 0.001 rad/s,
#: Command.TorqueRef in 1e-5 N.m
NATIVE_QUANTA = Quanta(speed=_rounded(0.001), reference=_rounded(0.001), torque=_rounded(1e-5))


def ecu_quanta(case: EcuCase) -> Quanta:
    """The ECU's DBC, through cantools (the codec both the ECU and the bench use), in the units of the case."""
    db = cantools.database.load_file(case.dbc)

    def carried(message_name: str, signal: str, unit: float) -> Callable[[float], float]:
        message = db.get_message_by_name(message_name)
        others = {other.name: 0 for other in message.signals}

        def carry(value: float) -> float:
            data = message.encode({**others, signal: value / unit})
            return message.decode(data, decode_choices=False)[signal] * unit
        return carry

    return Quanta(speed=carried(*case.speed, case.speed_unit_rad_s),
                  reference=carried(*case.reference, case.speed_unit_rad_s),
                  torque=carried(*case.command, case.command_unit_nm))


def law_under_the_same_timing(run: EcuRun, used_tick: list[int], scenario, quanta: Quanta) -> dict[str, np.ndarray]:
    """The native reference (the bench's conditioned law) against the same drive with the ECU run's timing, each
    quantity as ``quanta`` carries it: its n-th command computed from the tick the ECU's n-th was computed from,
    and applied over the periods the bench applied the ECU's (the newest that came before each tick; an idle
    zero over the first). Returns its trace's time, speed, reference and applied torque columns, and, for each
    command that came before the last period, the speed and reference its law read."""
    trace = run.trace
    ticks = len(trace["t_s"])
    # the reference values the scenario can have in force: the one the ECU read was one of them, carried
    levels = [scenario.reference.initial, *(value for _, value in scenario.reference.steps)]
    law = SpeedLoopController.from_settings("conditioned", scenario.controller)
    law.reset(quanta.reference(scenario.reference.initial))
    drive = PmsmDrive(scenario.plant)
    drive.reset(scenario.initial_speed_rad_s)
    speed, applied = np.empty(ticks), np.full(ticks, math.nan)
    read_speed, read_reference, outputs = (np.empty(len(used_tick)) for _ in range(3))
    newest_by_tick = {run.commands[n][0]: n for n in range(len(used_tick))}  # the run tick during which it came
    torque, n_done = 0.0, 0
    for k in range(ticks):
        speed[k] = drive.speed_rad_s
        if k == ticks - 1:
            break
        # the commands that came during period k - 1 (computed from ticks <= k - 1): the newest is applied at k
        while n_done < len(used_tick) and run.commands[n_done][0] <= k - 1:
            # the level the ECU had last heard (its reference comes in a frame of its own, on the ECU's timing),
            # snapped to one the scenario can have: a wrong conversion of it still shows as a wrong quantum
            level = min(levels, key=lambda value: abs(value - run.log[n_done]["speed_ref_rad_s"]))
            read_speed[n_done] = quanta.speed(speed[max(used_tick[n_done], 0)])
            read_reference[n_done] = quanta.reference(level)
            outputs[n_done] = quanta.torque(law.update(read_reference[n_done], read_speed[n_done]).output)
            n_done += 1
        if k and k - 1 in newest_by_tick:
            torque = outputs[newest_by_tick[k - 1]]
        applied[k] = torque
        drive.step(torque, float(trace["load_torque_nm"][k]), scenario.control_period_s)
    return {"t_s": trace["t_s"], "speed_rad_s": speed, "speed_ref_rad_s": trace["speed_ref_rad_s"],
            "torque_applied_nm": applied, "read_speed_rad_s": read_speed[:n_done],
            "read_reference_rad_s": read_reference[:n_done]}


#: The replay on the ECU's quanta and the run differ only where the bench, the ECU and the case convert a unit
#: with their products in another order (a few ulps): a quantisation turned the other way by those would
#: break the match, at odds of an ulp to a quantum a value
REPLAY_RELATIVE = 1e-12
#: ... and near zero (a speed or a torque that crosses it), an absolute floor in the value's unit (rad/s, N.m):
#: a few ulps of the run's largest values (100 rad/s: 1.4e-14 an ulp)
REPLAY_FLOOR = 1e-12


def check_the_replay(run: EcuRun, replay: dict[str, np.ndarray]) -> None:
    """The ECU's run is the replay of the native law on its DBC's quanta under its own timing: each command's
    speed and reference as the ECU read them, the torque the plant applied over each period and the speed at
    each tick. The first difference is the defect's place: a feedback, reference or command conversion."""
    def first_difference(ours, theirs) -> str:
        n = int(np.flatnonzero(~np.isclose(ours, theirs, rtol=REPLAY_RELATIVE, atol=REPLAY_FLOOR))[0])
        return f"at {n}: the run's {ours[n]!r}, the replay's {theirs[n]!r}"

    for column, ours in (("read_speed_rad_s", [row["speed_rad_s"] for row in run.log]),
                         ("read_reference_rad_s", [row["speed_ref_rad_s"] for row in run.log]),
                         ("torque_applied_nm", run.trace["torque_applied_nm"][:-1]),
                         ("speed_rad_s", run.trace["speed_rad_s"])):
        theirs = replay[column][:len(ours)]
        if column in ("torque_applied_nm", "speed_rad_s"):  # every tick replayed (a command only up to the last one)
            assert len(theirs) == len(ours), f"{column}: the replay has {len(theirs)} values, the run {len(ours)}"
        ours = np.asarray(ours[:len(theirs)])
        assert np.allclose(ours, theirs, rtol=REPLAY_RELATIVE, atol=REPLAY_FLOOR), \
            f"{column} {first_difference(ours, theirs)}"


def step_scores(scenario, columns) -> dict[str, float]:
    scores = score_step(columns["t_s"], columns["speed_rad_s"], step_time_s=scenario.step_time_s,
                        start_value=scenario.step_start_rad_s, target_value=scenario.step_target_rad_s,
                        reference=columns["speed_ref_rad_s"], settings=scenario.scoring,
                        final_value=scenario.step_target_rad_s if scenario.final_value_is_target else None).as_dict()
    return {key: scores[key] for key in STEP_SCORES}


# -- a run: the stand-in in its own process, hil plant against it -------------------------------------

#: sh -c SCRIPT PYTHON OUT "STAND-IN ARGS" HIL-ARGS...: the stand-in in the background, then hil; stopped by pid
STAND_IN_SCRIPT = (
    'python="$0" out="$1" stand_in="$2"; shift 2; '
    '"$python" $stand_in > "$out/stand_in.log" 2>&1 & pid=$!; '
    '"$python" -m harness.cli "$@"; rc=$?; kill "$pid"; wait "$pid"; exit "$rc"'
)


def mapping_for_test(case: EcuCase, folder: Path, period_s: float = 1e-3,
                     heartbeat_timeout_s: float | None = 30.0) -> Path:
    """The example's mapping for a test: a long enable timeout (the stand-in process may take seconds to start on
    a busy machine, or tens in the vcan lane's guest: the enable frames are repeated until its heartbeat says it
    runs, an event, not a wait) and a long heartbeat timeout (the machine's pauses are not the ECU's silence:
    that is its own test, with None: the mapping's own); the cycles scaled to ``period_s`` (the example's are
    for 1 ms)."""
    text = (case.folder / "mapping.toml").read_text()
    text = text.replace(f'dbc = "{case.name}.dbc"', f'dbc = "{case.dbc}"')
    text = text.replace("cycle_s = 0.001", f"cycle_s = {period_s!r}").replace("cycle_s = 0.01", f"cycle_s = {10 * period_s!r}")
    text = text.replace("[enable]\n", "[enable]\ntimeout_s = 120.0\n")
    if heartbeat_timeout_s is not None:
        text = text.replace("[heartbeat]\n", f"[heartbeat]\ntimeout_s = {heartbeat_timeout_s!r}\n")
    path = folder / f"{case.name}.toml"
    path.write_text(text)
    return path


def check_free_running(trace: dict[str, np.ndarray]) -> None:
    """Over [k, k+1) the plant applied the newest command that came before tick k's feedback (filed under tick
    k - 1), else what it applied before (an idle zero before the first)."""
    applied, commanded = trace["torque_applied_nm"], trace["torque_command_nm"]
    held = 0.0
    for k in range(len(applied) - 1):
        if k and not math.isnan(commanded[k - 1]):
            held = commanded[k - 1]
        assert applied[k] == held, k


def run_and_check_stand_in(case: EcuCase, folder: Path, bundled: str, settings: Mapping[str, Any],
                           bus_args: list[str], wrapper: list[str],
                           stand_in_options: tuple[str, ...] = ()) -> dict[str, float]:
    """``hil plant BUNDLED --set KEY=VALUE... --ecu MAPPING`` (``settings``: the scenario's overrides) against the
    stand-in in its own process on ``bus_args`` (inside ``wrapper``: scripts/netns-run for udp_multicast), then
    every check of this module; prints the timing and the scores, and returns the ECU's step scores."""
    import json
    import shlex
    import sys

    from conftest import run_process, set_args
    from harness.kinds import load_scenario
    from realtime_record import check_drive_replay

    scenario = load_scenario(bundled, settings)
    out, log = folder / "run", folder / "ecu.csv"
    out.mkdir()
    stand_in = " ".join(shlex.quote(a) for a in [*case.stand_in_args(log), *stand_in_options, *bus_args])
    result = run_process([*wrapper, "sh", "-c", STAND_IN_SCRIPT, sys.executable, str(out), stand_in, "plant",
                          bundled, *set_args(settings),
                          "--ecu", str(mapping_for_test(case, folder, scenario.control_period_s)),
                          *bus_args, "--no-rrd", "--force", "--out", str(out)], timeout_s=900)
    assert result.returncode == 0, result.stderr + (out / "stand_in.log").read_text()
    report = json.loads((out / "report.json").read_text())
    outcome = report["results"]["external"]
    timing = outcome["timing"]
    print(f"\n{case.name}: {timing['missing_commands']} periods without a command, overruns {timing['overruns']}, "
          f"latency p50 {timing['loop_latency_s']['p50'] * 1e3:.3f} ms, bus load {timing['bus_load_pct']:.1f} %")
    assert outcome["complete"] and outcome["fault"] is None
    assert timing["mode"] == "free_running" and report["ecu"]["name"] and not report["ecu"]["lockstep"]
    assert timing["frame_checks"]["bad_total"] == 0 and timing["ecu"]["error"].endswith("(0)")

    run = read_ecu_run(out, "external", case, log)
    check_free_running(run.trace)
    check_drive_replay(scenario, run.trace)
    used_tick = check_against_its_log(run, case)
    bench_law_gives_its_commands(run, scenario)
    replay = law_under_the_same_timing(run, used_tick, scenario, ecu_quanta(case))
    native = law_under_the_same_timing(run, used_tick, scenario, NATIVE_QUANTA)
    ours, replayed, theirs = (step_scores(scenario, columns) for columns in (run.trace, replay, native))
    for score in STEP_SCORES:
        print(f"  {score}: ECU {ours[score]:.6g}, the native law under the same timing on its DBC "
              f"{replayed[score]:.6g}, on the bench's {theirs[score]:.6g}")
    check_the_replay(run, replay)
    for score in STEP_SCORES:
        assert math.isclose(ours[score], replayed[score], rel_tol=1e-9) or math.isnan(ours[score]) and \
            math.isnan(replayed[score]), score
    return ours


def native_free_running(folder: Path, bundled: str, settings: Mapping[str, Any], bus_args: list[str],
                        wrapper: list[str]) -> dict:
    """The native reference itself, free-running on the bench's own protocol (examples/ecu/bench_protocol: the
    reference conditioned node in its own process): its result, for the scores beside the ECU's (printed: how
    they compare depends on the two runs' timing, the machine's business)."""
    import json

    from conftest import run_hil, set_args

    out = folder / "native"
    result = run_hil("run", bundled, *set_args(settings), "--strategy", "conditioned", "--ecu",
                     str(ECU_EXAMPLES / "bench_protocol" / "mapping.toml"), *bus_args, "--no-rrd", "--out", str(out),
                     wrapper=wrapper, timeout_s=900)
    assert result.returncode == 0, result.stderr
    return json.loads((out / "report.json").read_text())["results"]["conditioned"]
