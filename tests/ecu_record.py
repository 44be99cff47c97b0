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
the ECU's inputs gives its outputs, to the bit. :func:`native_under_the_same_timing` then runs the native
reference, quantised as the bench's own DBC quantises it, against the same plant with the same timing (each
command computed from the tick the ECU computed it from, applied at the tick the bench applied it): what the
ECU's scores are compared with, within :func:`quantisation_tolerance`. That holds at any load: how many
commands came in time is the machine's business, and it is the same for both.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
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
#: The bench's own DBC's quanta (dbc/hil_bench.dbc): Feedback.Speed and SpeedReference.SpeedRef, Command.TorqueRef
NATIVE_SPEED_QUANTUM_RAD_S = 0.001
NATIVE_TORQUE_QUANTUM_NM = 1e-5
STEP_SCORES = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s")


@dataclass(frozen=True)
class EcuCase:
    """One stand-in ECU, as its DBC and its README describe it (independently of its mapping file)."""

    name: str                      # its folder under examples/ecu
    node_id: int
    node_id_shift: int
    speed: tuple[str, str]         # the feedback message and signal the ECU's law reads
    command: tuple[str, str]       # the command message and signal
    speed_unit_rad_s: float        # one unit of the speed signal, in rad/s
    command_unit_nm: float         # one unit of the command signal's physical value, in N.m
    #: the half-quantum of each quantity on this DBC, in the bench's units (rad/s, N.m), and as a function
    #: of the value for a float32 signal (relative half-ulp 2**-24)
    speed_half_quantum: float
    speed_relative: float
    torque_half_quantum: float
    torque_relative: float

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
FLOAT32_RELATIVE = 2.0 ** -24

ODRIVE = EcuCase("odrive_style", 1, 5, ("Get_Encoder_Estimates", "Vel_Estimate"), ("Set_Input_Torque", "Input_Torque"),
                 speed_unit_rad_s=2 * math.pi, command_unit_nm=1.0, speed_half_quantum=0.0,
                 speed_relative=FLOAT32_RELATIVE, torque_half_quantum=0.0, torque_relative=FLOAT32_RELATIVE)
VESC = EcuCase("vesc_style", 0x2A, 0, ("STATUS", "Erpm"), ("SET_CURRENT", "Current"),
               speed_unit_rad_s=2 * math.pi / 60 / POLE_PAIRS, command_unit_nm=KT_NM_PER_A,
               speed_half_quantum=0.5 * 2 * math.pi / 60 / POLE_PAIRS, speed_relative=0.0,
               torque_half_quantum=0.5e-3 * KT_NM_PER_A, torque_relative=0.0)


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
    assert shared >= len(run.trace["t_s"]) // 2, f"only {shared} commands in the frame log"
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


def native_under_the_same_timing(run: EcuRun, used_tick: list[int], scenario) -> dict[str, np.ndarray]:
    """The native reference (the same law on the bench's DBC's quanta) against the same drive with the ECU run's
    timing: its n-th command computed from the tick the ECU's n-th was computed from, and applied over the
    periods the bench applied the ECU's (the newest that came before each tick). Returns its trace's speed,
    reference and time columns."""
    trace = run.trace
    ticks = len(trace["t_s"])
    period_s = scenario.control_period_s
    q_speed, q_torque = NATIVE_SPEED_QUANTUM_RAD_S, NATIVE_TORQUE_QUANTUM_NM
    # the reference values the scenario can have in force: the ECU's (quantised) one snaps to its own
    levels = [scenario.reference.initial, *(value for _, value in scenario.reference.steps)]
    law = SpeedLoopController.from_settings("conditioned", scenario.controller)
    law.reset(round(scenario.reference.initial / q_speed) * q_speed)
    drive = PmsmDrive(scenario.plant)
    drive.reset(scenario.initial_speed_rad_s)
    speed = np.empty(ticks)
    newest_by_tick: dict[int, int] = {}  # the run tick during which it came: the newest command's index
    for n in range(len(used_tick)):
        newest_by_tick[run.commands[n][0]] = n
    outputs: dict[int, float] = {}
    applied, n_done = 0.0, 0
    for k in range(ticks):
        speed[k] = drive.speed_rad_s
        if k == ticks - 1:
            break
        # the commands that came during period k - 1 (computed from ticks <= k - 1): the newest is applied at k
        while n_done < len(used_tick) and run.commands[n_done][0] <= k - 1:
            tick = max(used_tick[n_done], 0)
            reference = min(levels, key=lambda level: abs(level - run.log[n_done]["speed_ref_rad_s"]))
            out = law.update(round(reference / q_speed) * q_speed, round(speed[tick] / q_speed) * q_speed).output
            outputs[n_done] = round(out / q_torque) * q_torque
            n_done += 1
        if k - 1 in newest_by_tick and newest_by_tick[k - 1] < len(used_tick):
            applied = outputs[newest_by_tick[k - 1]]
        drive.step(applied, float(trace["load_torque_nm"][k]), period_s)
    return {"t_s": trace["t_s"], "speed_rad_s": speed, "speed_ref_rad_s": trace["speed_ref_rad_s"]}


def step_scores(scenario, columns) -> dict[str, float]:
    scores = score_step(columns["t_s"], columns["speed_rad_s"], step_time_s=scenario.step_time_s,
                        start_value=scenario.step_start_rad_s, target_value=scenario.step_target_rad_s,
                        reference=columns["speed_ref_rad_s"], settings=scenario.scoring,
                        final_value=scenario.step_target_rad_s if scenario.final_value_is_target else None).as_dict()
    return {key: scores[key] for key in STEP_SCORES}


def closed_loop_l1(scenario, ticks: int = 4000) -> tuple[float, float]:
    """The l1 norms of the linear loop's impulse responses (the bench's period, one period of command delay,
    the PI of the scenario, the drive's J and B, no saturation): from an error on the measured speed to the
    speed (rad/s per rad/s), and from an error on the applied torque to the speed (rad/s per N.m). A bounded
    error e on every sample moves the speed by at most l1 * e (the loop's peak-to-peak gain)."""
    motor = scenario.plant.motor
    j, b, ts = motor.inertia_kg_m2, motor.viscous_friction_nm_s, scenario.control_period_s
    kp, ki = scenario.controller.gains.kp_nm_s_per_rad, scenario.controller.gains.ki_nm_per_rad
    a = math.exp(-b * ts / j)
    gain = (1 - a) / b if b else ts / j  # zero-order-hold speed response to a torque held over a period
    norms = []
    for injected in ("measurement", "torque"):
        w = integrator = 0.0
        pending = 0.0  # the command computed at k - 1, applied over [k, k+1)
        total = 0.0
        for k in range(ticks):
            noise = 1.0 if (injected == "measurement" and k == 0) else 0.0
            disturbance = 1.0 if (injected == "torque" and k == 0) else 0.0
            error = -(w + noise)
            command = kp * error + integrator
            integrator += ki * ts * error
            w = a * w + gain * (pending + disturbance)
            pending = command
            total += abs(w)
        norms.append(total)
    return norms[0], norms[1]


def quantisation_tolerance(case: EcuCase, scenario, native: dict[str, np.ndarray]) -> dict[str, float]:
    """How far the ECU's step scores may be from the native reference's under the same timing, from the
    quanta alone.

    Each sample the ECU's law reads a speed at most ``d_fb`` from the native one (the two DBCs' half-quanta;
    float32's relative half-ulp at the run's top speed) and a reference ``d_ref`` away (the ECU's quantised
    step target); the plant applies a torque at most ``d_tq`` from the native one. The loop's peak-to-peak
    gains (:func:`closed_loop_l1`) bound the speed's deviation: ``d_w = l1_fb (d_fb + d_ref) + l1_tq d_tq``
    (a reference offset acts on the error as a measurement offset does). The overshoot moves by at most
    ``d_w``; an interpolated crossing by ``d_w / |slope|`` there, plus a period (the samples the scorer sees);
    the peak, a sample, by the width of the top of the native peak within ``2 d_w``, plus a period.
    """
    speed, t_s = native["speed_rad_s"], native["t_s"]
    top = float(np.max(np.abs(speed)))
    target = scenario.step_target_rad_s
    d_fb = case.speed_half_quantum + case.speed_relative * top + 0.5 * NATIVE_SPEED_QUANTUM_RAD_S
    in_units = target / case.speed_unit_rad_s  # the step target as the ECU's reference signal carries it
    carried = round(in_units) if case.speed_half_quantum else float(np.float32(in_units))
    ecu_target = carried * case.speed_unit_rad_s
    d_ref = abs(ecu_target - target) + 0.5 * NATIVE_SPEED_QUANTUM_RAD_S
    torque_limit = scenario.controller.torque_limit_nm
    d_tq = case.torque_half_quantum + case.torque_relative * torque_limit + 0.5 * NATIVE_TORQUE_QUANTUM_NM
    l1_fb, l1_tq = closed_loop_l1(scenario)
    d_w = l1_fb * (d_fb + d_ref) + l1_tq * d_tq
    period = scenario.control_period_s
    slope = np.gradient(speed, t_s)
    scores = step_scores(scenario, native)

    def crossing(at_s: float) -> float:
        k = int(np.clip(np.searchsorted(t_s, at_s), 1, len(t_s) - 1))
        steepness = max(abs(slope[k - 1]), abs(slope[k]), 1e-9)
        return d_w / steepness + period

    peak = int(np.argmax(speed))
    near_top = np.flatnonzero(speed >= speed[peak] - 2 * d_w)
    return {
        "d_w_rad_s": d_w,
        "overshoot": d_w,
        "rise_time_s": crossing(scenario.step_time_s + scores["rise_time_s"]),
        "settling_time_s": crossing(scenario.step_time_s + scores["settling_time_s"]),
        "peak_time_s": (near_top.max() - near_top.min()) * period + period,
    }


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
    native = native_under_the_same_timing(run, used_tick, scenario)
    ours, theirs = step_scores(scenario, run.trace), step_scores(scenario, native)
    tolerance = quantisation_tolerance(case, scenario, native)
    for score in STEP_SCORES:
        print(f"  {score}: ECU {ours[score]:.6g}, native under the same timing {theirs[score]:.6g}, "
              f"tolerance {tolerance[score]:.3g}")
    window_end_s = scenario.duration_s - scenario.step_time_s
    for score in STEP_SCORES:
        a, b = ours[score], theirs[score]
        if math.isnan(a) and math.isnan(b):
            continue  # undefined in both: e.g. never settled by the end of a run whose timing was wrecked
        if math.isnan(a) or math.isnan(b):  # defined in one only: the other's instant is at the run's end, within
            a, b = (window_end_s, b) if math.isnan(a) else (a, window_end_s)
        assert abs(a - b) <= tolerance[score], score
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
