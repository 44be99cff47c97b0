"""A realtime run read back from what it recorded, and the protocol's guarantees checked against the record.

What realtime guarantees (``docs/protocol.md``, "Timing") does not depend on how loaded the machine is: over
[k, k+1) the plant applies the answer to tick k - d (d = ``command_delay_periods``) if it had come by then, else
the newest earlier answer it has (the command in force is held); once no answer has come for
``watchdog_periods`` periods it latches CONTROLLER_TIMEOUT and applies its idle command. How many answers come
in time is the machine's business; these checks hold for any number.

The record, read independently of the bench's codec and clock:

* the frame log (python-can's ``can.LogReader`` on the BLF, every frame decoded with the DBC through
  cantools) holds the frames in the order the bench sent and received them. The run's feedback frames are
  those after the last ``BenchControl`` START (the warm-up's and the handshakes' come before it); the k-th
  is tick k. An answer belongs to the newest tick sent before it with the counter it echoes, and it was
  *heard* during the tick of the newest feedback sent before it;
* the bench decides what to apply over [k, k+1) just after it has sent feedback k and read what had come
  meanwhile. So an answer heard before tick k had come by the decision at k, one heard during tick k may
  have (the frames read then are the first few the log shows after feedback k, in order: a prefix), and
  one heard later had not. The record pins every decision down to one of these prefixes, usually to one
  command, sometimes to a few: the trace must show one of them, exactly;
* the trace (``trace_<strategy>.csv``, written with 17 significant digits: every float as it was) holds the
  answer filed under each tick, what was applied over each period and the plant's state at each tick.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np

from harness.record.trace import read_trace_csv
from plant.pmsm_drive import PmsmDrive

DBC = Path(__file__).resolve().parents[1] / "dbc" / "hil_bench.dbc"
#: ``watchdog_periods`` longer than any test's run: for the tests whose subject is not the watchdog, a pause of
#: the machine must not trip it
NO_WATCHDOG = 100000


@dataclass(frozen=True)
class LoopFrames:
    """A kind of loop as docs/protocol.md names its frames, and the trace the columns of its commands."""

    feedback: str                     # the plant's frame of every tick; its ``Counter`` is the tick's
    answer: str                       # the controller's answer; its ``CounterEcho`` names the tick
    command_signals: tuple[str, ...]  # what the plant applies, from the answer
    command_columns: tuple[str, ...]  # the trace's answer to each tick, per signal
    applied_columns: tuple[str, ...]  # the trace's applied command over each period, per signal
    idle: tuple[float, ...]           # applied before the first answer and once faulted


SPEED_LOOP = LoopFrames("Feedback", "Command", ("TorqueRef",), ("torque_command_nm",), ("torque_applied_nm",),
                        (0.0,))
PHASE_CURRENT = LoopFrames("PhaseCurrents", "PhaseVoltageCommand", ("Va", "Vb", "Vc"),
                           ("va_command_v", "vb_command_v", "vc_command_v"),
                           ("va_applied_v", "vb_applied_v", "vc_applied_v"), (0.0, 0.0, 0.0))


@dataclass(frozen=True)
class Answer:
    tick: int                   # the tick it answers
    heard_tick: int             # the newest tick whose feedback had gone out when it was received
    values: tuple[float, ...]   # its command signals, scaled by the DBC
    first: bool                 # the first answer to its tick (a second is a duplicate: never applied)


@dataclass(frozen=True)
class RunLog:
    """The run's answers in the order the bench received them, and its number of ticks."""

    ticks: int
    answers: tuple[Answer, ...]
    counter_modulus: int

    @property
    def first_answers(self) -> tuple[Answer, ...]:
        return tuple(a for a in self.answers if a.first)


def as_sent(values: tuple[float, ...]) -> tuple[float, ...]:
    """A plant that applies a command as it came (the speed loop's drive limits its current itself)."""
    return values


def read_run_log(blf: Path, frames: LoopFrames) -> RunLog:
    """The run's feedback ticks and answers from the frame log, decoded with the DBC by cantools."""
    db = cantools.database.load_file(DBC)
    control, feedback, answer = (db.get_message_by_name(name) for name in ("BenchControl", frames.feedback,
                                                                           frames.answer))
    commands = {str(name): value for value, name in control.get_signal_by_name("BenchCommand").choices.items()}
    modulus = 1 << feedback.get_signal_by_name("Counter").length
    with can.LogReader(blf) as reader:
        logged = list(reader)
    sent_control = [i for i, msg in enumerate(logged) if msg.arbitration_id == control.frame_id and not msg.is_rx]

    def command_of(i: int) -> int:
        return control.decode(logged[i].data, decode_choices=False)["BenchCommand"]

    run_start = max(i for i in sent_control if command_of(i) == commands["START"]) + 1
    run_end = min([i for i in sent_control if i >= run_start and command_of(i) == commands["STOP"]],
                  default=len(logged))
    tick, answers, answered = -1, [], set()
    for msg in logged[run_start:run_end]:
        if msg.arbitration_id == feedback.frame_id and not msg.is_rx:
            tick += 1
            counter = feedback.decode(msg.data)["Counter"]
            assert counter == tick % modulus, f"feedback {tick} carries counter {counter}"
        elif msg.arbitration_id == answer.frame_id and msg.is_rx and tick >= 0:
            signals = answer.decode(msg.data, decode_choices=False)
            answers_tick = tick - (tick - signals["CounterEcho"]) % modulus
            if answers_tick >= 0:
                values = tuple(float(signals[name]) for name in frames.command_signals)
                answers.append(Answer(answers_tick, tick, values, answers_tick not in answered))
                answered.add(answers_tick)
    return RunLog(tick + 1, tuple(answers), modulus)


def check_commands_recorded(trace: dict[str, np.ndarray], run: RunLog, frames: LoopFrames) -> None:
    """The trace files under each tick the first answer to it in the frame log, bit for bit; NaN if none."""
    expected = np.full((run.ticks, len(frames.command_signals)), math.nan)
    for a in run.first_answers:
        expected[a.tick] = a.values
    recorded = np.column_stack([trace[column] for column in frames.command_columns])
    assert recorded.shape == expected.shape
    np.testing.assert_array_equal(recorded, expected)


def check_applied(trace: dict[str, np.ndarray], run: RunLog, frames: LoopFrames, delay_periods: int,
                  fault_tick: int | None,
                  applied_of: Callable[[tuple[float, ...]], tuple[float, ...]] = as_sent) -> int:
    """Over every period [k, k+1) the trace applied what the protocol says, given what the log says had come
    by the decision at k (the module's docstring); the idle command from ``fault_tick`` on. ``applied_of``:
    the plant's own treatment of a command (the phase loop clips it to the bus). Returns the number of
    periods the log left two or more commands for (all of them checked)."""
    applied = np.column_stack([trace[column] for column in frames.applied_columns])
    first = run.first_answers
    heard = [a.heard_tick for a in first]
    held: Answer | None = None
    undetermined = 0
    for k in range(run.ticks - 1):
        if fault_tick is not None and k >= fault_tick:
            assert tuple(applied[k]) == frames.idle, f"tick {k}: {applied[k]} applied after the fault at {fault_tick}"
            continue
        had_come, may_have_come = bisect.bisect_left(heard, k), bisect.bisect_right(heard, k)
        options: dict[tuple[float, ...], Answer | None] = {}  # applied command -> the answer it is
        for come in range(had_come, may_have_come + 1):
            answer = newest_due(first[:come], k, delay_periods, held, run.counter_modulus)
            options[frames.idle if answer is None else applied_of(answer.values)] = answer
        undetermined += len(options) > 1
        actual = tuple(float(v) for v in applied[k])
        assert actual in options, (f"tick {k}: applied {actual}, but the frame log allows only " + ", ".join(
            f"{v} (the answer to tick {a.tick if a else None})" for v, a in options.items()))
        held = options[actual]
    return undetermined


def newest_due(come: Sequence[Answer], k: int, delay_periods: int, held: Answer | None,
               modulus: int) -> Answer | None:
    """The answer the plant applies over [k, k+1) when the answers ``come`` have come: the newest to a tick
    at most k - d and newer than the one it holds (a counter names only the newest ``modulus`` ticks), else
    the one it holds (None: nothing yet)."""
    oldest = max(held.tick if held else -1, k - modulus)
    due = [a for a in come if oldest < a.tick <= k - delay_periods]
    return max(due, key=lambda a: a.tick) if due else held


def watchdog_ticks(run: RunLog, watchdog_periods: int) -> tuple[list[int], bool]:
    """The ticks at which, by the log, the watchdog may latch, and whether it must latch at the last of them.

    It latches at the first tick more than ``watchdog_periods`` after the tick in which the last answer was
    heard; an answer heard during that very tick may have come just before the decision and put it off."""
    heard = [a.heard_tick for a in run.answers]  # every answer, a duplicate too, is a sign of life
    possible = []
    for k in range(run.ticks - 1):
        come = bisect.bisect_left(heard, k)
        last_heard = heard[come - 1] if come else 0  # the clock counts from tick 0
        if k - last_heard > watchdog_periods:
            possible.append(k)
            if bisect.bisect_right(heard, k) == come:  # nothing heard during tick k: it latches here
                return possible, True
    return possible, False


def check_command_counts(timing: dict, run: RunLog, delay_periods: int) -> None:
    """The report's command accounting against the log: duplicates, out of order and missing exactly; late
    (came after the decision at its tick + d) between those heard after that tick and those heard during it
    too (which came either just before or just after the decision)."""
    first = run.first_answers
    assert timing["duplicate_commands"] == len(run.answers) - len(first)
    newest, out_of_order = -1, 0
    for a in first:
        out_of_order += a.tick < newest
        newest = max(newest, a.tick)
    assert timing["out_of_order_commands"] == out_of_order
    due = max(run.ticks - 1 - delay_periods, 0)
    assert timing["missing_commands"] == due - sum(a.tick < due for a in first)
    surely_late = sum(a.tick + delay_periods < a.heard_tick for a in first)
    maybe_late = sum(a.tick + delay_periods <= a.heard_tick for a in first)
    assert surely_late <= timing["late_commands"] <= maybe_late


def timing_line(timing: dict, undetermined: int) -> str:
    """What timing the run had, for the test's output: reported, never asserted."""
    lateness, latency = timing["tick_lateness_s"], timing["loop_latency_s"]
    return (f"timing: {timing['periods']} periods in {timing['wall_s']:.3f} s; tick lateness p50/p99/max "
            f"{lateness['p50'] * 1e3:.3f}/{lateness['p99'] * 1e3:.3f}/{lateness['max'] * 1e3:.3f} ms; "
            f"overruns {timing['overruns']}; loop latency p99 {latency['p99'] * 1e3:.3f} ms; late "
            f"{timing['late_commands']}, missing {timing['missing_commands']}; periods the log left open "
            f"between two commands: {undetermined}")


def check_run(out: Path, name: str, scenario, frames: LoopFrames,
              applied_of: Callable[[tuple[float, ...]], tuple[float, ...]] = as_sent
              ) -> tuple[dict, dict[str, np.ndarray], RunLog]:
    """Every check above on run ``name`` in ``out`` (its report.json, trace and frame log), whose only possible
    fault is the watchdog's: latched only at a tick the record allows, the idle command from there on.
    Prints the run's timing. Returns the result, the trace and the log."""
    outcome = json.loads((out / "report.json").read_text())["results"][name]
    trace = read_trace_csv(out / f"trace_{name}.csv")
    run = read_run_log(out / f"frames_{name}.blf", frames)
    timing = outcome["timing"]
    assert run.ticks == timing["periods"] + 1 == len(trace["t_s"])
    check_commands_recorded(trace, run, frames)
    check_command_counts(timing, run, scenario.command_delay_periods)
    latch_ticks, must_latch = watchdog_ticks(run, scenario.watchdog_periods)
    if outcome["fault"] is None:
        fault_tick = None
        assert not must_latch, f"the watchdog should have latched at tick {latch_ticks[-1]}"
    else:
        assert outcome["fault"].startswith("controller timeout: "), outcome["fault"]
        fault_tick = round(outcome["fault_t_s"] / scenario.control_period_s)
        assert fault_tick in latch_ticks, f"latched at tick {fault_tick}; by the frame log at {latch_ticks}"
    undetermined = check_applied(trace, run, frames, scenario.command_delay_periods, fault_tick, applied_of)
    print(timing_line(timing, undetermined))
    return outcome, trace, run


STATE_COLUMNS = ("speed_rad_s", "iq_a", "id_a")


def check_drive_replay(scenario, trace: dict[str, np.ndarray]) -> None:
    """The drive (plant/pmsm_drive.py) stepped directly, one control period at a time, with the torque and
    the load the trace applied, gives the trace's state at every tick. The same model with the same step
    on the same inputs gives the same floats, so the tolerance is zero, whatever the timing was."""
    drive = PmsmDrive(scenario.plant)
    drive.reset(scenario.initial_speed_rad_s)
    replay = {column: np.empty(len(trace["t_s"])) for column in STATE_COLUMNS}
    for k in range(len(trace["t_s"])):
        if k:
            drive.step(trace["torque_applied_nm"][k - 1], trace["load_torque_nm"][k - 1], scenario.control_period_s)
        for column in STATE_COLUMNS:
            replay[column][k] = getattr(drive, column)
    for column in STATE_COLUMNS:
        np.testing.assert_array_equal(trace[column], replay[column], err_msg=column)
