#!/usr/bin/env python3
"""A stand-in drive ECU speaking a VESC-style protocol (``vesc_style.dbc``, README.md).

It models someone else's firmware: python-can, cantools and the standard library only, never the
bench's packages. It runs the speed PI with conditioned integration (Espina et al., eq (12)) behind
the reference pre-filter of eq (10), in SI units, on its own timer, and puts its saturated output on
the bus as a q-axis current, ``SET_CURRENT`` = torque / kt. The discrete law is the bench's reference ``conditioned`` strategy
(harness/controllers/speed/), operation for operation, so fed the same inputs it gives the same
torque bit for bit.

    python examples/ecu/vesc_style/stand_in.py -i socketcan -c vcan0 --node-id 0x2A --log ecu.csv
"""

from __future__ import annotations

import argparse
import csv
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import can
import cantools

DBC_PATH = Path(__file__).with_name("vesc_style.dbc")

# scenarios/espina_table2_1khz.toml: [controller] kp_nm_s_per_rad, ki_nm_per_rad, torque_limit_nm,
# prefilter = true, and [scenario] control_period_s.
DEFAULT_KP_NM_S_PER_RAD = 0.2209
DEFAULT_KI_NM_PER_RAD = 25.28
DEFAULT_TORQUE_LIMIT_NM = 1.6
DEFAULT_PERIOD_S = 1e-3
DEFAULT_HEARTBEAT_PERIOD_S = 0.01
DEFAULT_FEEDBACK_TIMEOUT_S = 0.05
DEFAULT_NODE_ID = 0x2A
MAX_NODE_ID = 0xFF            # the low byte of the 29-bit id
# plant/presets/espina_table1.toml (Espina et al., Table I): pole_pairs, magnet_flux_wb.
DEFAULT_POLE_PAIRS = 4
DEFAULT_FLUX_LINKAGE_WB = 0.046
#: feedback frames over which the timer's phase follows the host's cycle (_follow_phase)
SYNC_WINDOW = 50
MAX_WAIT_S = 0.05             # longest blocking receive: how soon a stop request is seen at worst

IDLE, CLOSED_LOOP = "idle", "closed_loop"
FEEDBACK_TIMEOUT, INJECTED_FAULT = "feedback_timeout", "injected_fault"
LOG_COLUMNS = ("t_s", "speed_rad_s", "speed_ref_rad_s", "torque_nm", "sent_value")


# --- the control law -------------------------------------------------------------------------------

class PreFilter:
    """Reference pre-filter F(s) = 1 / ((Kp/Ki) s + 1), Espina et al. eq (10).

    Exact for a reference held between samples: ``y[k] = y[k-1] + (1 - exp(-Ts/tau)) (r[k] - y[k-1])``,
    reacting to r[k] in the same sample. Disabled, it passes the reference through.
    """

    def __init__(self, kp_nm_s_per_rad: float, ki_nm_per_rad: float, period_s: float, enabled: bool = True) -> None:
        self.time_constant_s = kp_nm_s_per_rad / ki_nm_per_rad
        self.enabled = enabled
        self._alpha = 1.0 - math.exp(-period_s / self.time_constant_s)
        self.output_rad_s = 0.0

    def reset(self, speed_ref_rad_s: float = 0.0) -> None:
        self.output_rad_s = float(speed_ref_rad_s)

    def update(self, speed_ref_rad_s: float) -> float:
        if not self.enabled:
            self.output_rad_s = speed_ref_rad_s
        else:
            self.output_rad_s += self._alpha * (speed_ref_rad_s - self.output_rad_s)
        return self.output_rad_s


class ConditionedSpeedPI:
    """Speed PI saturated at +-e_sat with conditioned integration, Espina et al. eq (12) (Fig. 10).

    ``u[k] = Kp e[k] + I[k]``, ``u_sat[k] = clip(u[k], -e_sat, e_sat)``; forward Euler
    ``I[k+1] = I[k] + Ts Ki e[k]`` only while ``u[k] == u_sat[k]``, else ``I[k+1] = I[k]``.
    """

    def __init__(self, kp_nm_s_per_rad: float, ki_nm_per_rad: float, torque_limit_nm: float, period_s: float) -> None:
        self.kp_nm_s_per_rad = kp_nm_s_per_rad
        self.ki_nm_per_rad = ki_nm_per_rad
        self.torque_limit_nm = torque_limit_nm
        self.period_s = period_s
        self.integrator_nm = 0.0

    def reset(self) -> None:
        self.integrator_nm = 0.0

    def update(self, error_rad_s: float) -> float:
        integrator_nm = self.integrator_nm
        unsaturated_nm = self.kp_nm_s_per_rad * error_rad_s + integrator_nm
        torque_nm = min(max(unsaturated_nm, -self.torque_limit_nm), self.torque_limit_nm)
        if unsaturated_nm == torque_nm:
            self.integrator_nm = integrator_nm + self.period_s * self.ki_nm_per_rad * error_rad_s
        return torque_nm


class SpeedLaw:
    """Pre-filter (eq (10)) then the conditioned PI (eq (12)): one control tick a call, torque out (N.m)."""

    def __init__(self, kp_nm_s_per_rad: float, ki_nm_per_rad: float, torque_limit_nm: float, period_s: float,
                 prefilter: bool = True) -> None:
        self.prefilter = PreFilter(kp_nm_s_per_rad, ki_nm_per_rad, period_s, prefilter)
        self.pi = ConditionedSpeedPI(kp_nm_s_per_rad, ki_nm_per_rad, torque_limit_nm, period_s)

    def reset(self, speed_ref_rad_s: float = 0.0) -> None:
        self.pi.reset()
        self.prefilter.reset(speed_ref_rad_s)

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> float:
        return self.pi.update(self.prefilter.update(speed_ref_rad_s) - speed_rad_s)


# --- the protocol ----------------------------------------------------------------------------------

def torque_constant_nm_per_a(pole_pairs: int, flux_linkage_wb: float) -> float:
    """kt = 1.5 P lambda: the PMSM's torque per q-axis ampere (Espina et al., eq (3) at i_d = 0)."""
    return 1.5 * pole_pairs * flux_linkage_wb


class VescStyleProtocol:
    """The VESC-style frames of one controller: ``(packet_id << 8) | controller_id``, 29-bit, big-endian."""

    SET_CURRENT, SET_RPM, STATUS, SET_ENABLE, ECU_STATE = 0x01, 0x03, 0x09, 0x50, 0x51

    def __init__(self, db: cantools.database.Database, controller_id: int, pole_pairs: int,
                 flux_linkage_wb: float) -> None:
        self.controller_id = controller_id
        self.pole_pairs = pole_pairs
        self.kt_nm_per_a = torque_constant_nm_per_a(pole_pairs, flux_linkage_wb)
        self._rad_s_per_erpm = math.tau / 60.0 / pole_pairs
        self._current = db.get_message_by_name("SET_CURRENT")
        self._ecu_state = db.get_message_by_name("ECU_STATE")
        self._received = {self.frame_id(packet): db.get_message_by_name(name)
                          for packet, name in ((self.SET_RPM, "SET_RPM"), (self.STATUS, "STATUS"),
                                               (self.SET_ENABLE, "SET_ENABLE"))}
        enable = self._received[self.frame_id(self.SET_ENABLE)].get_signal_by_name("Enable").conversion
        self._enable, self._disable = enable.choice_to_number("ENABLE"), enable.choice_to_number("DISABLE")
        state = self._ecu_state.get_signal_by_name("State").conversion
        self._disabled, self._enabled, self._faulted = (state.choice_to_number(name)
                                                        for name in ("DISABLED", "ENABLED", "FAULT"))
        fault = self._ecu_state.get_signal_by_name("Fault").conversion
        self._errors = {None: fault.choice_to_number("FAULT_CODE_NONE"),
                        FEEDBACK_TIMEOUT: fault.choice_to_number("FAULT_CODE_FEEDBACK_TIMEOUT"),
                        INJECTED_FAULT: fault.choice_to_number("FAULT_CODE_INJECTED")}
        self._alive = 0

    def frame_id(self, packet_id: int) -> int:
        return packet_id << 8 | self.controller_id

    def filters(self) -> list[dict]:
        """What the ECU accepts: the bench's frames to this controller (never its own, which udp_multicast echoes)."""
        return [{"can_id": frame_id, "can_mask": 0x1FFFFFFF, "extended": True} for frame_id in self._received]

    def erpm_to_rad_s(self, erpm: float) -> float:
        """Electrical rpm to mechanical rad/s: erpm * 2 pi / 60 / P."""
        return erpm * self._rad_s_per_erpm

    def decode(self, msg: can.Message) -> tuple[str, float] | None:
        """("enable" | "disable" | "speed" | "reference" | "other", value), or None for a frame it ignores.

        Raises ValueError (or cantools' DecodeError) for a frame that does not fit its message.
        """
        if not msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        message = self._received.get(msg.arbitration_id)
        if message is None:
            return None
        signals = message.decode(bytes(msg.data), decode_choices=False)
        packet_id = msg.arbitration_id >> 8
        if packet_id == self.SET_ENABLE:
            if signals["Enable"] == self._enable:
                return ("enable", 1.0)
            if signals["Enable"] == self._disable:
                return ("disable", 0.0)
            return ("other", float(signals["Enable"]))
        if packet_id == self.STATUS:
            return ("speed", self.erpm_to_rad_s(signals["Erpm"]))
        return ("reference", self.erpm_to_rad_s(signals["Rpm"]))  # SET_RPM

    def heartbeat(self, state: str, error: str | None) -> can.Message:
        if state == CLOSED_LOOP:
            ecu_state = self._enabled
        else:
            ecu_state = self._disabled if error is None else self._faulted
        data = self._ecu_state.encode({"State": ecu_state, "Fault": self._errors[error], "Alive": self._alive})
        self._alive = (self._alive + 1) % 256
        return can.Message(arbitration_id=self.frame_id(self.ECU_STATE), data=data, is_extended_id=True)

    def command(self, torque_nm: float) -> tuple[can.Message, float]:
        """``SET_CURRENT`` for ``torque_nm`` (current = torque / kt), and the signal's raw value (mA) as encoded."""
        data = self._current.encode({"Current": torque_nm / self.kt_nm_per_a})
        raw = self._current.decode(data, decode_choices=False, scaling=False)["Current"]
        return can.Message(arbitration_id=self.frame_id(self.SET_CURRENT), data=data, is_extended_id=True), raw

    def error_code(self, error: str | None) -> int:
        return self._errors[error]


def finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"non-finite value {value!r}")
    return value


# --- the ECU: state machine and timer ------------------------------------------------------------

class StandInEcu:
    """IDLE / CLOSED_LOOP, the heartbeat, the control timer and the faults (README.md, "State machine").

    One thread, like a firmware main loop: it blocks in the bus's receive until the next deadline or
    the next frame. Deadlines are absolute, ``start + k * period`` on ``clock``: no drift; a deadline
    missed by more than a period is skipped (counted in ``missed_ticks``), the phase kept.
    """

    def __init__(self, bus: can.BusABC, protocol, law: SpeedLaw, *, period_s: float, heartbeat_period_s: float,
                 feedback_timeout_s: float, fail_after_s: float | None = None, silent_after_s: float | None = None,
                 log=None, clock: Callable[[], float] = time.perf_counter,
                 stderr=sys.stderr) -> None:
        self.bus, self.protocol, self.law, self.log, self.clock, self.stderr = bus, protocol, law, log, clock, stderr
        self.period_s = period_s
        self.heartbeat_period_s = heartbeat_period_s
        self.feedback_timeout_s = feedback_timeout_s
        self.fail_after_s = fail_after_s
        self.silent_after_s = silent_after_s
        self.state = IDLE
        self.error: str | None = None
        self.speed_rad_s = 0.0
        self.speed_ref_rad_s = 0.0
        self.silent = False
        self.ignored: Counter[str] = Counter()
        self.missed_ticks = 0
        self.send_errors = 0

    # deadlines
    @staticmethod
    def _next_deadline(origin_s: float, period_s: float, k: int, now_s: float) -> tuple[int, int]:
        """The index of the deadline after deadline ``k`` (skipping those already past), and how many were skipped."""
        k += 1
        skipped = max(0, math.floor((now_s - origin_s) / period_s) + 1 - k)
        return k + skipped, skipped

    def serve(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set."""
        now_s = self.clock()
        self._started_s = now_s
        self._heartbeat_k = 0
        self._silent_at_s = math.inf  # from the first closed loop on, if --silent-after-s
        while not stop.is_set():
            wake_s = self.on_time(self.clock())
            msg = self._receive(min(max(wake_s - self.clock(), 0.0), MAX_WAIT_S))
            if msg is not None:
                self.on_frame(msg, self.clock())

    def _receive(self, timeout_s: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout=timeout_s)
        except can.CanOperationError as err:
            if err.__cause__ is None or isinstance(err.__cause__, OSError):
                raise
            self.ignored["undecodable"] += 1  # a udp_multicast datagram that is not a frame
            return None

    def on_time(self, now_s: float) -> float:
        """Everything due at ``now_s``; returns the next deadline."""
        if not self.silent and now_s >= self._silent_at_s:
            self.silent = True
            print("stand-in ECU: silent from now on (--silent-after-s)", file=self.stderr, flush=True)
        heartbeat_s = self._started_s + self._heartbeat_k * self.heartbeat_period_s
        if now_s >= heartbeat_s:
            self._send(self.protocol.heartbeat(self.state, self.error))
            self._heartbeat_k, _ = self._next_deadline(self._started_s, self.heartbeat_period_s,
                                                       self._heartbeat_k, now_s)
            heartbeat_s = self._started_s + self._heartbeat_k * self.heartbeat_period_s
        wake_s = min(heartbeat_s, self._silent_at_s) if not self.silent else math.inf
        if self.state != CLOSED_LOOP:
            return wake_s
        if now_s - self._heard_s > self.feedback_timeout_s:
            self._fault(FEEDBACK_TIMEOUT)
            return wake_s
        if now_s >= self._fail_at_s:
            self._fault(INJECTED_FAULT)
            return wake_s
        if self._tick_origin_s is not None:
            tick_s = self._tick_origin_s + self._tick_k * self.period_s
            if now_s >= tick_s:
                self._tick(now_s)
                self._tick_k, skipped = self._next_deadline(self._tick_origin_s, self.period_s, self._tick_k, now_s)
                self.missed_ticks += skipped
                tick_s = self._tick_origin_s + self._tick_k * self.period_s
            wake_s = min(wake_s, tick_s)
        return min(wake_s, self._heard_s + self.feedback_timeout_s, self._fail_at_s)

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        try:
            event = self.protocol.decode(msg)
        except (ValueError, cantools.database.DecodeError) as err:
            self.ignored["malformed"] += 1
            if self.ignored["malformed"] == 1:
                print(f"stand-in ECU: ignoring a frame that does not fit its message (0x{msg.arbitration_id:X}: "
                      f"{err}); later ones are only counted", file=self.stderr, flush=True)
            return
        if event is None:
            return
        kind, value = event
        if kind == "speed":
            self.speed_rad_s = value
            if self.state == CLOSED_LOOP:
                self._heard_s = now_s
                if self._tick_origin_s is None:
                    # Half a period after the host's cycle (CANopen-SYNC style): README.md, "The control timer".
                    self._tick_origin_s = now_s + 0.5 * self.period_s
                    self._tick_k = 0
                    self._earliest_s, self._arrivals = math.inf, 0
                else:
                    self._follow_phase(now_s)
        elif kind == "reference":
            self.speed_ref_rad_s = value
        elif kind == "enable":
            if self.state != CLOSED_LOOP:
                self._enter_closed_loop(now_s)
        elif kind == "disable":
            if self.state == CLOSED_LOOP:
                self._leave_closed_loop()
        else:
            self.ignored[kind] += 1

    def _follow_phase(self, now_s: float) -> None:
        """Keep the ticks half a period after the host's cycle: after each SYNC_WINDOW feedback frames, move
        them by the earliest frame's offset from where it was expected (a frame only ever comes late, so the
        earliest is the cycle's), as a drive locked to its host's SYNC does."""
        period_s = self.period_s
        offset_s = (now_s + 0.5 * period_s - self._tick_origin_s) % period_s
        if offset_s >= 0.5 * period_s:
            offset_s -= period_s
        self._earliest_s = min(self._earliest_s, offset_s)
        self._arrivals += 1
        if self._arrivals == SYNC_WINDOW:
            self._tick_origin_s += self._earliest_s
            self._earliest_s, self._arrivals = math.inf, 0

    def _enter_closed_loop(self, now_s: float) -> None:
        self.law.reset(self.speed_ref_rad_s)
        self.state = CLOSED_LOOP
        self.error = None
        self._closed_loop_s = self._heard_s = now_s
        self._fail_at_s = math.inf if self.fail_after_s is None else now_s + self.fail_after_s
        if self.silent_after_s is not None and self._silent_at_s == math.inf:
            self._silent_at_s = now_s + self.silent_after_s
        self._tick_origin_s = None
        self._tick_k = 0

    def _leave_closed_loop(self) -> None:
        self.state = IDLE
        self._send(self.protocol.command(0.0)[0])

    def _fault(self, error: str) -> None:
        self.error = error
        self._leave_closed_loop()
        print(f"stand-in ECU: fault {error} (error code 0x{self.protocol.error_code(error):X}): IDLE until "
              "the next enable request", file=self.stderr, flush=True)

    def _tick(self, now_s: float) -> None:
        speed_rad_s, speed_ref_rad_s = self.speed_rad_s, self.speed_ref_rad_s
        torque_nm = self.law.update(speed_ref_rad_s, speed_rad_s)
        msg, sent_value = self.protocol.command(torque_nm)
        self._send(msg)
        if self.log is not None:
            self.log.writerow((now_s - self._closed_loop_s, speed_rad_s, speed_ref_rad_s, torque_nm, sent_value))

    def _send(self, msg: can.Message) -> None:
        if self.silent:
            return
        try:
            self.bus.send(msg)
        except can.CanError:
            self.send_errors += 1


# --- command line ----------------------------------------------------------------------------------

class OneLineParser(argparse.ArgumentParser):
    """Bad arguments: one line on stderr, exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def non_negative(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def node_id(text: str) -> int:
    value = int(text, 0)
    if not 0 <= value <= MAX_NODE_ID:
        raise argparse.ArgumentTypeError(f"must be 0..{MAX_NODE_ID}, got {text!r}")
    return value


def pole_pairs(text: str) -> int:
    value = int(text, 0)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="vesc_style/stand_in.py",
                           description="Stand-in drive ECU, VESC style (examples/ecu/vesc_style/README.md).")
    parser.add_argument("-i", "--interface", required=True, help="python-can interface (socketcan, udp_multicast, virtual, ...)")
    parser.add_argument("-c", "--channel", required=True, help="python-can channel (vcan0, 239.74.163.2, ...)")
    parser.add_argument("--node-id", "--controller-id", dest="node_id", type=node_id, default=DEFAULT_NODE_ID,
                        help="VESC controller id, 0..255 (default 0x2A)")
    parser.add_argument("--pole-pairs", type=pole_pairs, default=DEFAULT_POLE_PAIRS,
                        help="P: erpm = rpm * P, and kt = 1.5 P lambda (default 4)")
    parser.add_argument("--flux-linkage-wb", type=positive, default=DEFAULT_FLUX_LINKAGE_WB,
                        help="lambda, the magnet flux linkage (default 0.046)")
    parser.add_argument("--period-s", type=positive, default=DEFAULT_PERIOD_S, help="control period (default 0.001)")
    parser.add_argument("--kp", type=positive, default=DEFAULT_KP_NM_S_PER_RAD, help="Kp, N.m.s/rad (default 0.2209)")
    parser.add_argument("--ki", type=positive, default=DEFAULT_KI_NM_PER_RAD, help="Ki, N.m/rad (default 25.28)")
    parser.add_argument("--torque-limit-nm", type=positive, default=DEFAULT_TORQUE_LIMIT_NM,
                        help="e_sat, the torque limit (default 1.6)")
    parser.add_argument("--no-prefilter", action="store_true", help="leave out the pre-filter of eq (10)")
    parser.add_argument("--heartbeat-period-s", type=positive, default=DEFAULT_HEARTBEAT_PERIOD_S,
                        help="heartbeat period (default 0.01)")
    parser.add_argument("--feedback-timeout-s", type=positive, default=DEFAULT_FEEDBACK_TIMEOUT_S,
                        help="enabled without speed feedback this long: FAULT_CODE_FEEDBACK_TIMEOUT (default 0.05)")
    parser.add_argument("--log", type=Path, help="CSV, one row per control tick in closed loop")
    parser.add_argument("--fail-after-s", type=non_negative, help="FAULT_CODE_INJECTED this long after enabling")
    parser.add_argument("--silent-after-s", type=non_negative, help="send nothing at all from this long after entering closed loop")
    return parser


def open_bus(args: argparse.Namespace) -> can.BusABC:
    # fd=False: udp_multicast opens in FD mode otherwise; the other interfaces take it too.
    return can.Bus(interface=args.interface, channel=args.channel, fd=False)


def main(argv: list[str] | None = None, bus_factory: Callable[[argparse.Namespace], can.BusABC] = open_bus,
         stop: threading.Event | None = None) -> int:
    """Run the ECU until SIGTERM/SIGINT (in the main thread) or until ``stop`` is set; 0 on a clean stop.

    ``bus_factory`` opens the bus from the parsed arguments (a test passes its own, or uses
    ``-i virtual``); ``stop`` lets a test run this in a thread.
    """
    stop = threading.Event() if stop is None else stop
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGTERM, signal.SIGINT):
            previous[signum] = signal.signal(signum, lambda *_: stop.set())
    try:
        return _run(build_parser().parse_args(argv), bus_factory, stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run(args: argparse.Namespace, bus_factory, stop: threading.Event) -> int:
    prog = "vesc_style/stand_in.py"
    try:
        db = cantools.database.load_file(DBC_PATH, strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
        print(f"{prog}: error: cannot load {DBC_PATH}: {err}", file=sys.stderr)
        return 1
    try:
        log_file = open(args.log, "w", newline="") if args.log is not None else None
    except OSError as err:
        print(f"{prog}: error: cannot write the log {args.log}: {err.strerror}", file=sys.stderr)
        return 2
    try:
        protocol = VescStyleProtocol(db, args.node_id, args.pole_pairs, args.flux_linkage_wb)
        try:
            bus = bus_factory(args)
        except Exception as err:  # noqa: BLE001 - any interface's failure: one line, never a traceback
            print(f"{prog}: error: cannot open {args.interface} channel {args.channel}: {err}", file=sys.stderr)
            return 1
        try:
            bus.set_filters(protocol.filters())
            log = None
            if log_file is not None:
                log = csv.writer(log_file)
                log.writerow(LOG_COLUMNS)
            law = SpeedLaw(args.kp, args.ki, args.torque_limit_nm, args.period_s, prefilter=not args.no_prefilter)
            ecu = StandInEcu(bus, protocol, law, period_s=args.period_s, heartbeat_period_s=args.heartbeat_period_s,
                             feedback_timeout_s=args.feedback_timeout_s, fail_after_s=args.fail_after_s,
                             silent_after_s=args.silent_after_s, log=log)
            print(f"stand-in ECU: node {args.node_id} on {args.interface}:{args.channel}, period {args.period_s:g} s, "
                  "IDLE until enabled", file=sys.stderr, flush=True)
            try:
                ecu.serve(stop)
            except can.CanError as err:
                print(f"{prog}: error: the bus failed: {err}", file=sys.stderr)
                return 1
        finally:
            bus.shutdown()
    finally:
        if log_file is not None:
            log_file.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
