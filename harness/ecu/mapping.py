"""A mapping file: a real ECU's own protocol (its DBC) bound onto the roles of the bench's loop.

``hil run SCENARIO --ecu MAPPING`` and ``hil plant SCENARIO --ecu MAPPING``
read a TOML file (``docs/ecu-mapping.md`` has every key; the examples are in
``examples/ecu/``)::

    [ecu]                       # the ECU's DBC, and the node id its ids carry
    [feedback.speed]            # plant -> ECU, each at its cycle
    [reference.speed]           # bench -> ECU, on change and at its cycle
    [command.torque]            # ECU -> plant (or [command.current], through k_t)
    [heartbeat] [error]         # what the ECU says of itself
    [enable] [disable]          # the frames that put it into and out of closed loop
    [checksum.MESSAGE]          # a checksum the ECU's protocol puts in a message

Each role names a message and a signal of that DBC and the unit of the signal
(:mod:`harness.ecu.quantities`). The file is checked against the DBC, the
kind's roles and the scenario when it is loaded: every mistake is a line of
its own naming the file and the key (:class:`MappingError`), all of them at once.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.ecu.quantities import Conversion, EcuRoles, Motor, conversion, unit_name
from harness.errors import DbcError, InputError
from harness.limits import MAX_SCENARIO_FILE_BYTES
from harness.schema import one_line
from harness.wire.codec import Codec, Frame

#: The checksums a ``[checksum.MESSAGE]`` table can name (:mod:`harness.ecu.link` computes them).
#: ``e2e_bench`` is the bench's own protection (``docs/protocol.md``): CRC-8/SAE-J1850 over the id and payload.
CHECKSUMS = ("e2e_bench", "crc8_sae_j1850", "sum8", "xor8")
#: Bench quantities a sequence frame's value may name (``"@control_period_us"``).
BENCH_VALUES = ("@control_period_us",)
#: A heartbeat missed for this many of its cycles is lost, and never less than HEARTBEAT_MIN_TIMEOUT_S (a
#: busy host's scheduling pauses reach tens of milliseconds).
HEARTBEAT_CYCLES = 10
HEARTBEAT_MIN_TIMEOUT_S = 0.1
ENABLE_TIMEOUT_S = 5.0   # for the heartbeat to show a running state, unless [enable] timeout_s says
REPEAT_S = 0.25          # the enable frames are sent again this often until it does

ROLE_KEYS = {"message", "signal", "unit", "scale", "offset", "cycle_s", "counter", "echo", "values"}
TABLE_KEYS = {
    "ecu": {"name", "dbc", "node_id", "node_id_shift", "node_id_bits", "dbc_node", "ignore", "warm_up_s"},
    "heartbeat": {"message", "signal", "running", "timeout_s", "cycle_s", "counter"},
    "error": {"message", "signal", "ok"},
    "enable": {"send", "timeout_s", "repeat_s"},
    "disable": {"send"},
}
CHECKSUM_KEYS = {"signal", "algorithm", "data_id"}
STEP_KEYS = {"message", "values", "counter"}


class MappingError(InputError):
    """A mapping file with mistakes: one line each (``str`` joins them with newlines)."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


@dataclass(frozen=True)
class Binding:
    """One role bound to one signal of the ECU's DBC.

    ``cycle_s``: how often the bench sends it (feedback, reference), or how often the ECU is expected to
    (a command: None, not checked). ``counter``: a rolling counter signal in the same message, which the
    bench increments per frame it sends, or checks on each frame it receives. ``echo`` (a command only):
    the signal that echoes the feedback's counter, which lockstep needs. ``values``: the message's other
    signals, constant (0 where not given).
    """

    table: str
    role: str
    message: str
    signal: str
    conversion: Conversion
    cycle_s: float | None
    counter: str | None = None
    echo: str | None = None
    values: Mapping[str, float] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"{self.table}.{self.role}"


@dataclass(frozen=True)
class Watch:
    """A signal the ECU reports: the heartbeat's state (``good``: the running states) or its error
    (``good``: the values that mean no error). ``timeout_s``: the heartbeat is lost after this long."""

    message: str
    signal: str
    good: frozenset[float]
    timeout_s: float | None = None
    counter: str | None = None


@dataclass(frozen=True)
class SequenceFrame:
    message: str
    values: Mapping[str, float | str]  # a number, or a name of BENCH_VALUES
    counter: str | None = None         # a rolling counter, +1 each time the frame is sent


@dataclass(frozen=True)
class FrameSequence:
    """The frames of an enable or disable sequence, and (enable) how long to wait for a running heartbeat."""

    frames: tuple[SequenceFrame, ...]
    timeout_s: float = ENABLE_TIMEOUT_S
    repeat_s: float = REPEAT_S


@dataclass(frozen=True)
class Checksum:
    message: str
    signal: str
    algorithm: str
    data_id: int


@dataclass(frozen=True)
class EcuMapping:
    """A checked mapping file; frames are named by their DBC message (``frame_id`` adds the node id)."""

    path: Path
    sha256: str
    name: str
    codec: Codec
    node_id: int
    node_id_shift: int
    bindings: tuple[Binding, ...]
    heartbeat: Watch | None
    error: Watch | None
    enable: FrameSequence | None
    disable: FrameSequence | None
    checksums: Mapping[str, Checksum]
    ignore: tuple[str, ...]
    #: free-running: feedback of the initial state exchanged this long before the run, its commands discarded
    #: (None: the realtime clock's WARM_UP_PERIODS)
    warm_up_s: float | None = None

    def binding(self, table: str, role: str) -> Binding | None:
        return next((b for b in self.bindings if b.table == table and b.role == role), None)

    def of(self, table: str) -> tuple[Binding, ...]:
        return tuple(b for b in self.bindings if b.table == table)

    @property
    def command(self) -> Binding:
        return self.of("command")[0]

    @property
    def echo_of(self) -> Binding | None:
        """The feedback binding whose counter the command echoes (lockstep needs one), if any."""
        if self.command.echo is None:
            return None
        return next(b for b in self.of("feedback") if b.counter is not None)

    def bench_sends(self) -> tuple[str, ...]:
        """The messages the bench sends: the feedback, the reference, the enable and disable frames."""
        names = {b.message for b in self.bindings if b.table != "command"}
        names |= {f.message for s in (self.enable, self.disable) if s for f in s.frames}
        return tuple(sorted(names))

    def frame_id(self, message: str) -> int:
        return self.codec.frame(message).frame_id | (self.node_id << self.node_id_shift)

    def id_text(self, message: str) -> str:
        """``0x02E``, or ``0x0000012A`` for a 29-bit id."""
        return f"0x{self.frame_id(message):08X}" if self.codec.frame(message).is_extended_id else \
            f"0x{self.frame_id(message):03X}"

    def describe(self) -> dict[str, Any]:
        """report.json's ``ecu``: what was mapped, and how."""
        return {
            "mapping": str(self.path), "sha256": self.sha256, "name": self.name, "dbc": str(self.codec.path),
            "node_id": self.node_id,
            "roles": {b.key: {"message": b.message, "signal": b.signal, "id": self.id_text(b.message),
                              "conversion": b.conversion.described, "cycle_s": b.cycle_s} for b in self.bindings},
            "heartbeat": None if self.heartbeat is None else f"{self.heartbeat.message}.{self.heartbeat.signal}",
            "error": None if self.error is None else f"{self.error.message}.{self.error.signal}",
            "lockstep": self.echo_of is not None,
        }


def load_mapping(path: str | Path, roles: EcuRoles, motor: Motor, period_s: float, fd: bool = False) -> EcuMapping:
    """Read and check a mapping file against its DBC, the kind's ``roles``, the ``motor`` (for erpm and k_t) and
    the scenario's control period; MappingError with every mistake, one line each."""
    path = Path(path)
    try:
        if not path.is_file():
            raise MappingError([f"{path}: no such mapping file" if not path.exists() else f"{path}: not a file"])
        if path.stat().st_size > MAX_SCENARIO_FILE_BYTES:
            raise MappingError([f"{path}: {path.stat().st_size:,} bytes, more than a mapping file may have"])
        data = path.read_bytes()
    except OSError as err:
        raise MappingError([f"{path}: cannot read the mapping file: {err.strerror or err}"]) from err
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise MappingError([one_line(f"{path}: not valid TOML: {err}")]) from err
    parser = _Parser(path, raw, roles, motor, period_s, fd)
    mapping = parser.parse(hashlib.sha256(data).hexdigest())
    if parser.errors:
        raise MappingError(parser.errors)
    return mapping


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class _Parser:
    """Checks a mapping's tables one by one, collecting every mistake (``errors``) instead of stopping."""

    def __init__(self, path: Path, raw: dict[str, Any], roles: EcuRoles, motor: Motor, period_s: float,
                 fd: bool) -> None:
        self.path, self.raw, self.roles, self.motor, self.period_s, self.fd = path, raw, roles, motor, period_s, fd
        self.errors: list[str] = []
        self.codec: Codec | None = None
        self.node_id, self.node_id_shift, self.node_id_bits = 0, 0, 0
        self.dbc_node: str | None = None
        self.sent_by: dict[str, tuple[str, str]] = {}  # message: (who sends it, the key that says so)
        self.used: dict[tuple[str, str], str] = {}     # (message, signal): the key that took it
        self.checked_ids: set[str] = set()             # messages whose id was checked (one line a mistake)

    def fail(self, where: str, message: str) -> None:
        self.errors.append(one_line(f"{self.path}: {where}: {message}"))

    def table(self, name: str, allowed: set[str]) -> dict[str, Any]:
        """The top-level table ``[name]`` (empty if absent), its keys checked."""
        return self.keys(self.raw.get(name, {}), allowed, f"[{name}]") or {}

    def keys(self, table: Any, allowed: set[str], where: str) -> dict[str, Any] | None:
        """``table``'s keys checked; None (one line) if it is not a table."""
        if not isinstance(table, dict):
            self.fail(where, f"expected a table, got {table!r}")
            return None
        for key in table:
            if key not in allowed:
                self.fail(f"{where} {key}", f"unknown key; allowed: {', '.join(sorted(allowed))}")
        return table

    def use(self, where: str, message: str, signal: str) -> bool:
        """Claim a signal for one key; a signal two keys claim (two roles, a role and a counter or a checksum, a
        constant on a bound signal) is a mistake naming both."""
        taken = self.used.get((message, signal))
        if taken is not None:
            self.fail(where, f"{message}.{signal} is {taken}'s already")
            return False
        self.used[(message, signal)] = where
        return True

    # -- the whole file -------------------------------------------------------

    def parse(self, sha256: str) -> EcuMapping | None:
        tables = {"ecu", "checksum", *TABLE_KEYS, *self.roles.tables()}
        for name in self.raw:
            if name not in tables:
                self.fail(f"[{name}]", f"unknown table; allowed: {', '.join(sorted(tables))}")
        ecu = self.table("ecu", TABLE_KEYS["ecu"])
        self._dbc(ecu)
        if self.codec is None:
            return None
        self._node(ecu)
        bindings = [b for table, offered in self.roles.tables().items() for b in self._bindings(table, offered)]
        self._needs(bindings)
        heartbeat = self._heartbeat()
        error = self._error()
        enable = self._sequence("enable", heartbeat)
        disable = self._sequence("disable", heartbeat)
        checksums = self._checksums()
        ignore = self._ignore(ecu)
        self._echo(bindings)
        warm_up_s = ecu.get("warm_up_s")
        if warm_up_s is not None and (not _is_number(warm_up_s) or not 0 <= warm_up_s <= 10):
            self.fail("[ecu] warm_up_s", f"expected a number of seconds from 0 to 10, got {warm_up_s!r}")
        if self.errors:
            return None
        return EcuMapping(self.path, sha256, str(ecu.get("name", self.path.stem)), self.codec, self.node_id,
                          self.node_id_shift, tuple(bindings), heartbeat, error, enable, disable, checksums, ignore,
                          None if warm_up_s is None else float(warm_up_s))

    def _dbc(self, ecu: dict[str, Any]) -> None:
        dbc = ecu.get("dbc")
        if not isinstance(dbc, str) or not dbc:
            self.fail("[ecu] dbc", "missing: the ECU's DBC file (a path relative to the mapping file)"
                      if dbc is None else f"expected a file's path, got {dbc!r}")
            return
        dbc_path = (self.path.parent / dbc).resolve()
        try:
            self.codec = Codec(dbc_path, protect=False)
        except DbcError as err:
            self.fail("[ecu] dbc", str(err))
        if "name" in ecu and not isinstance(ecu["name"], str):
            self.fail("[ecu] name", f"expected a string, got {ecu['name']!r}")
        node = ecu.get("dbc_node")
        if node is not None and self.codec is not None:
            nodes = [n.name for n in self.codec.database.nodes] if self.codec else []
            if node not in nodes:
                self.fail("[ecu] dbc_node", f"the DBC has no node {node!r}; its nodes: {', '.join(nodes) or 'none'}")
            else:
                self.dbc_node = node

    def _node(self, ecu: dict[str, Any]) -> None:
        checks = (("node_id", 0, 0x1FFFFFFF), ("node_id_shift", 0, 28), ("node_id_bits", 0, 29))
        for key, low, high in checks:
            value = ecu.get(key, 0)
            if not (isinstance(value, int) and not isinstance(value, bool) and low <= value <= high):
                self.fail(f"[ecu] {key}", f"expected an integer from {low} to {high}, got {value!r}")
                return
        self.node_id, self.node_id_shift, self.node_id_bits = ecu.get("node_id", 0), ecu.get("node_id_shift", 0), \
            ecu.get("node_id_bits", 0)
        if self.node_id and not self.node_id_bits:
            self.fail("[ecu] node_id_bits", "missing: how many bits of the id the node id takes (with node_id_shift)")
        elif self.node_id >= 1 << self.node_id_bits:
            self.fail("[ecu] node_id", f"{self.node_id} does not fit in {self.node_id_bits} bits")
            self.node_id = 0  # one mistake: not one more for each message's id

    # -- messages and signals -------------------------------------------------

    def frame(self, where: str, message: Any) -> Frame | None:
        if not isinstance(message, str):
            self.fail(f"{where} message", "missing" if message is None else f"expected a message's name, got {message!r}")
            return None
        try:
            frame = self.codec.frame(message)
        except DbcError as err:
            self.fail(f"{where} message", str(err))
            return None
        if message in self.checked_ids:
            return frame
        self.checked_ids.add(message)
        field_mask = ((1 << self.node_id_bits) - 1) << self.node_id_shift
        limit = 0x1FFFFFFF if frame.is_extended_id else 0x7FF
        if frame.frame_id & field_mask:
            self.fail(f"{where} message", f"{message}'s DBC id {frame.frame_id:#x} has bits in the node id's field "
                      f"({field_mask:#x}): the DBC must give node 0's ids")
        elif frame.frame_id | (self.node_id << self.node_id_shift) > limit:
            self.fail(f"{where} message", f"{message}'s id with node id {self.node_id} does not fit in "
                      f"{'29' if frame.is_extended_id else '11'} bits")
        if frame.is_fd and not self.fd:
            self.fail(f"{where} message", f"{message} has {frame.length} bytes: a CAN FD frame, and the bus is not "
                      "opened in FD mode (--fd)")
        return frame

    def signal(self, where: str, frame: Frame, signal: Any, key: str = "signal") -> str | None:
        if not isinstance(signal, str):
            self.fail(f"{where} {key}", "missing" if signal is None else f"expected a signal's name, got {signal!r}")
            return None
        if signal not in frame.signal_names:
            self.fail(f"{where} {key}", frame._no_signal(signal))
            return None
        return signal

    def sender(self, where: str, frame: Frame, who: str) -> None:
        """Note who sends a message; a message both sides send, or one the DBC says the other side sends, is wrong."""
        other = "the ECU" if who == "the bench" else "the bench"
        seen = self.sent_by.get(frame.name)
        if seen is not None and seen[0] != who:
            self.fail(where, f"{frame.name} is sent by {who} here but by {other} in {seen[1]}")
            return
        self.sent_by.setdefault(frame.name, (who, where))
        if self.dbc_node is not None:
            senders = frame.message.senders or []
            if who == "the ECU" and self.dbc_node not in senders:
                self.fail(where, f"{frame.name} is sent by {', '.join(senders) or 'no node'} in the DBC, not by "
                          f"the ECU ({self.dbc_node})")
            if who == "the bench" and senders == [self.dbc_node]:
                self.fail(where, f"{frame.name} is sent by the ECU ({self.dbc_node}) in the DBC, not by the bench")

    def counter(self, where: str, frame: Frame, name: Any, claim: bool = True) -> str | None:
        """A rolling counter signal (``claim``: one of the message's roles', not a sequence frame's own)."""
        if name is None:
            return None
        signal = self.signal(where, frame, name, "counter")
        if signal is not None:
            definition = frame.message.get_signal_by_name(signal)
            if definition.is_float or definition.scale != 1 or definition.offset != 0 or definition.is_signed:
                self.fail(f"{where} counter", f"{frame.name}.{signal} is not an unsigned integer with scale 1: "
                          "it cannot count")
                return None
            if claim and not self.use(f"{where} counter", frame.name, signal):
                return None
        return signal

    def values(self, where: str, frame: Frame, values: Any, bench: bool = False) -> dict[str, float | str]:
        """Constant values of a frame's signals: numbers within what the signal carries, or choice names (and in a
        sequence's frame, ``bench``, a bench quantity of BENCH_VALUES)."""
        if values is None:
            return {}
        if not isinstance(values, dict):
            self.fail(f"{where} values", f"expected a table of signal = value, got {values!r}")
            return {}
        checked: dict[str, float | str] = {}
        for name, value in values.items():
            if self.signal(where, frame, name, f"values.{name}") is None:
                continue
            if not bench and not self.use(f"{where} values.{name}", frame.name, name):
                continue
            if bench and value in BENCH_VALUES:
                value = round(self.period_s * 1e6)  # checked as the number it will be; sent as the name says
                low, high = frame.bounds(name)
                if not low <= value <= high:
                    self.fail(f"{where} values.{name}", f"the control period, {value} us, does not fit "
                              f"{frame.name}.{name} (it carries {low:g} to {high:g})")
                else:
                    checked[name] = values[name]
                continue
            if isinstance(value, str):
                try:
                    value = frame.choice(name, value)
                except DbcError as err:
                    self.fail(f"{where} values.{name}", str(err))
                    continue
            if not _is_number(value):
                self.fail(f"{where} values.{name}", f"expected a number or a choice name, got {value!r}")
                continue
            low, high = frame.bounds(name)
            if not low <= value <= high:
                self.fail(f"{where} values.{name}", f"{value!r} does not fit {frame.name}.{name} "
                          f"(it carries {low:g} to {high:g})")
                continue
            checked[name] = value
        return checked

    def cycle(self, where: str, table: dict[str, Any], frame: Frame, required: bool) -> float | None:
        """A role's cycle: its own ``cycle_s``, else another role's of the same message, else the DBC's."""
        cycle_s = table.get("cycle_s", self._sibling_cycle(frame.name))
        if cycle_s is None:
            if required:
                self.fail(f"{where} cycle_s", f"missing: the DBC gives {frame.name} no cycle time")
            return None
        if not _is_number(cycle_s) or cycle_s <= 0:
            self.fail(f"{where} cycle_s", f"expected a number of seconds > 0, got {cycle_s!r}")
            return None
        periods = cycle_s / self.period_s
        if required and (round(periods) < 1 or abs(periods - round(periods)) > 1e-6 * periods):
            self.fail(f"{where} cycle_s", f"{cycle_s:g} s is not a whole number of the scenario's "
                      f"{self.period_s:g} s control periods")
            return None
        return float(cycle_s)

    def _sibling_cycle(self, message: str) -> float | None:
        for table_name in self.roles.tables():
            tables = self.raw.get(table_name, {})
            for table in tables.values() if isinstance(tables, dict) else ():
                if isinstance(table, dict) and table.get("message") == message and "cycle_s" in table:
                    return table["cycle_s"]
        return self.codec.frame(message).cycle_time_s

    # -- the roles ------------------------------------------------------------

    def _bindings(self, table_name: str, offered) -> list[Binding]:
        tables = self.raw.get(table_name, {})
        if not isinstance(tables, dict):
            self.fail(f"[{table_name}]", "expected a table of roles")
            return []
        bindings = []
        for role, table in tables.items():
            where = f"[{table_name}.{role}]"
            if role not in offered:
                allowed = ", ".join(offered) or "none for this kind of loop"
                self.fail(where, f"unknown role; [{table_name}] can bind: {allowed}")
                continue
            table = self.keys(table, ROLE_KEYS, where)
            binding = self._binding(table_name, role, table, where, offered[role].family) if table is not None else None
            if binding is not None:
                bindings.append(binding)
        return bindings

    def _binding(self, table_name: str, role: str, table: dict[str, Any], where: str, family: str) -> Binding | None:
        frame = self.frame(where, table.get("message"))
        if frame is None:
            return None
        signal = self.signal(where, frame, table.get("signal"))
        if signal is not None and not self.use(where, frame.name, signal):
            signal = None
        bench_sends = table_name != "command"
        self.sender(where, frame, "the bench" if bench_sends else "the ECU")
        counter = self.counter(where, frame, table.get("counter"))
        values = self.values(where, frame, table.get("values"))
        cycle_s = self.cycle(where, table, frame, required=bench_sends)
        echo = table.get("echo")
        if echo is not None:
            if bench_sends:
                self.fail(f"{where} echo", "only a command echoes a counter")
                echo = None
            else:
                echo = self.signal(where, frame, echo, "echo")
                if echo is not None and not self.use(f"{where} echo", frame.name, echo):
                    echo = None
        if signal is None:
            return None
        convert = self._conversion(where, table, frame, signal, family)
        if convert is None:
            return None
        return Binding(table_name, role, frame.name, signal, convert, cycle_s, counter, echo, values)

    def _conversion(self, where: str, table: dict[str, Any], frame: Frame, signal: str, family: str) -> Conversion | None:
        dbc_unit_text = frame.message.get_signal_by_name(signal).unit or ""
        dbc_unit = unit_name(dbc_unit_text) if dbc_unit_text else None
        if "scale" in table or "offset" in table:
            if "unit" in table:
                self.fail(f"{where} scale", "give either unit or scale (and offset), not both")
                return None
            scale, offset = table.get("scale", 1.0), table.get("offset", 0.0)
            if not _is_number(scale) or scale == 0 or not _is_number(offset):
                self.fail(f"{where} scale", f"expected a number other than 0 (and offset a number), got {scale!r}")
                return None
            return Conversion(float(scale), float(offset), f"x {scale:g} + {offset:g}")
        given = table.get("unit")
        if given is not None:
            unit = unit_name(given) if isinstance(given, str) else None
            if unit is None:
                self.fail(f"{where} unit", f"unknown unit {given!r}; give scale (and offset) instead")
                return None
        elif dbc_unit is None:
            said = f"in {dbc_unit_text!r}, a unit the bench does not know" if dbc_unit_text else "without a unit"
            self.fail(f"{where} unit", f"missing: the DBC has {frame.name}.{signal} {said}; give unit or scale")
            return None
        else:
            unit = dbc_unit
        try:
            converted = conversion(unit, family, self.motor)
        except ValueError as err:
            self.fail(f"{where} unit", f"{frame.name}.{signal}: {err}")
            return None
        if dbc_unit is not None and dbc_unit != unit:
            self.fail(f"{where} unit", f"{unit}, but the DBC has {frame.name}.{signal} in {dbc_unit_text} (scale "
                      "instead of unit overrides the DBC's)")
            return None
        return converted

    def _needs(self, bindings: list[Binding]) -> None:
        bound = {b.key for b in bindings}
        for group in self.roles.needs:
            if not bound & set(group) and not self.errors_about(group):
                names = " or ".join(f"[{g}]" for g in group)
                self.fail(names, "missing: the loop needs " + ("one of these roles bound" if len(group) > 1 else
                                                               "this role bound"))
        commands = [b for b in bindings if b.table == "command"]
        if len(commands) > 1:
            self.fail("[command]", f"binds {len(commands)} commands ({', '.join(b.key for b in commands)}); "
                      "the plant applies one")

    def errors_about(self, keys) -> bool:
        """Whether a mistake was already reported in one of these roles' tables (then it is not also unbound)."""
        return any(f"[{key}]" in line for key in keys for line in self.errors)

    def _heartbeat(self) -> Watch | None:
        if "heartbeat" not in self.raw:
            return None
        table = self.table("heartbeat", TABLE_KEYS["heartbeat"])
        frame = self.frame("[heartbeat]", table.get("message"))
        if frame is None:
            return None
        self.sender("[heartbeat]", frame, "the ECU")
        signal = self.signal("[heartbeat]", frame, table.get("signal"))
        counter = self.counter("[heartbeat]", frame, table.get("counter"))
        if signal is None or not self.use("[heartbeat]", frame.name, signal):
            return None
        running = table.get("running")
        if running is None or running == []:
            self.fail("[heartbeat] running", "missing: the states in which the ECU controls the motor")
            return None
        states = self._states("[heartbeat] running", frame, signal, running)
        cycle_s = self.cycle("[heartbeat]", table, frame, required=False)
        timeout_s = table.get("timeout_s")
        if timeout_s is None:
            if cycle_s is None:
                self.fail("[heartbeat] timeout_s", f"missing: the DBC gives {frame.name} no cycle time to derive it from")
                return None
            timeout_s = max(HEARTBEAT_CYCLES * cycle_s, HEARTBEAT_MIN_TIMEOUT_S)
        elif not _is_number(timeout_s) or timeout_s <= 0:
            self.fail("[heartbeat] timeout_s", f"expected a number of seconds > 0, got {timeout_s!r}")
            return None
        return Watch(frame.name, signal, states, float(timeout_s), counter)

    def _states(self, where: str, frame: Frame, signal: str, given: Any) -> frozenset[float]:
        given = given if isinstance(given, list) else [given]
        states = set()
        for value in given:
            if isinstance(value, str):
                try:
                    value = frame.choice(signal, value)
                except DbcError as err:
                    self.fail(where, str(err))
                    continue
            if not _is_number(value):
                self.fail(where, f"expected values or choice names of {frame.name}.{signal}, got {value!r}")
                continue
            states.add(value)
        return frozenset(states)

    def _error(self) -> Watch | None:
        if "error" not in self.raw:
            return None
        table = self.table("error", TABLE_KEYS["error"])
        frame = self.frame("[error]", table.get("message"))
        if frame is None:
            return None
        self.sender("[error]", frame, "the ECU")
        signal = self.signal("[error]", frame, table.get("signal"))
        if signal is None or not self.use("[error]", frame.name, signal):
            return None
        return Watch(frame.name, signal, self._states("[error] ok", frame, signal, table.get("ok", [0])))

    def _sequence(self, name: str, heartbeat: Watch | None) -> FrameSequence | None:
        if name not in self.raw:
            return None
        table = self.table(name, TABLE_KEYS[name])
        send = table.get("send", [])
        if not isinstance(send, list) or not send:
            self.fail(f"[{name}] send", "expected a list of { message = ..., values = { ... } } frames")
            return None
        frames = []
        for i, step in enumerate(send):
            where = f"[{name}] send[{i}]"
            step = self.keys(step, STEP_KEYS, where)
            frame = self.frame(where, step.get("message")) if step is not None else None
            if frame is None:
                continue
            self.sender(where, frame, "the bench")
            values = self.values(where, frame, step.get("values"), bench=True)
            frames.append(SequenceFrame(frame.name, values, self.counter(where, frame, step.get("counter"), claim=False)))
        timeout_s, repeat_s = table.get("timeout_s", ENABLE_TIMEOUT_S), table.get("repeat_s", REPEAT_S)
        for key, value in (("timeout_s", timeout_s), ("repeat_s", repeat_s)):
            if not _is_number(value) or value <= 0:
                self.fail(f"[{name}] {key}", f"expected a number of seconds > 0, got {value!r}")
        if name == "enable" and heartbeat is None and "heartbeat" not in self.raw:
            self.fail("[enable]", "needs a [heartbeat]: the state to wait for")
        return FrameSequence(tuple(frames), float(timeout_s) if _is_number(timeout_s) else ENABLE_TIMEOUT_S,
                             float(repeat_s) if _is_number(repeat_s) else REPEAT_S)

    def _checksums(self) -> dict[str, Checksum]:
        tables = self.raw.get("checksum", {})
        if not isinstance(tables, dict):
            self.fail("[checksum]", "expected a table of [checksum.MESSAGE] tables")
            return {}
        checksums = {}
        for message, table in tables.items():
            where = f"[checksum.{message}]"
            table = self.keys(table, CHECKSUM_KEYS, where)
            frame = self.frame(where, message) if table is not None else None
            if frame is None:
                continue
            if message not in self.sent_by:
                self.fail(where, f"no role, heartbeat, error or sequence of the mapping sends or reads {message}")
                continue
            signal = self.signal(where, frame, table.get("signal"))
            algorithm = table.get("algorithm")
            if algorithm not in CHECKSUMS:
                self.fail(f"{where} algorithm", f"expected one of {', '.join(CHECKSUMS)}, got {algorithm!r}")
                continue
            data_id = table.get("data_id", 0)
            if algorithm == "e2e_bench" and "data_id" in table:
                self.fail(f"{where} data_id", "e2e_bench covers the frame's own id: it takes no data_id")
                continue
            if not (isinstance(data_id, int) and not isinstance(data_id, bool) and 0 <= data_id <= 0xFFFF):
                self.fail(f"{where} data_id", f"expected an integer from 0 to 65535, got {data_id!r}")
                continue
            if signal is None or not self.use(where, frame.name, signal):
                continue
            definition = frame.message.get_signal_by_name(signal)
            if (definition.length != 8 or definition.start % 8 or definition.is_signed or definition.scale != 1
                    or definition.offset != 0 or definition.is_float):
                self.fail(f"{where} signal", f"{frame.name}.{signal} is not one whole unsigned byte: a checksum "
                          "here is 8 bits from a byte boundary")
                continue
            checksums[frame.name] = Checksum(frame.name, signal, algorithm, data_id)
        return checksums

    def _ignore(self, ecu: dict[str, Any]) -> tuple[str, ...]:
        ignore = ecu.get("ignore", [])
        if not isinstance(ignore, list):
            self.fail("[ecu] ignore", f"expected a list of message names, got {ignore!r}")
            return ()
        names = []
        for i, message in enumerate(ignore):
            frame = self.frame(f"[ecu] ignore[{i}]", message)
            if frame is None:
                continue
            if frame.name in self.sent_by:
                self.fail(f"[ecu] ignore[{i}]", f"{frame.name} is {self.sent_by[frame.name][1]}'s: a message the "
                          "mapping uses is not ignored")
                continue
            names.append(frame.name)
        return tuple(names)

    def _echo(self, bindings: list[Binding]) -> None:
        command = next((b for b in bindings if b.table == "command"), None)
        if command is None or command.echo is None:
            return
        counted = [b for b in bindings if b.table == "feedback" and b.counter is not None]
        if not counted and any("[feedback." in line for line in self.errors):
            return  # the feedback role with the counter is wrong already: one line a mistake
        if len(counted) != 1:
            self.fail(f"[{command.key}] echo", "echoes a feedback counter: exactly one [feedback.*] must have a "
                      f"counter, {len(counted)} do")
            return
        feedback = counted[0]
        low, high = self.codec.bounds(feedback.message, feedback.counter)
        echo_low, echo_high = self.codec.bounds(command.message, command.echo)
        if (low, high) != (echo_low, echo_high):
            self.fail(f"[{command.key}] echo", f"{command.message}.{command.echo} carries {echo_low:g} to "
                      f"{echo_high:g}, the counter it echoes {low:g} to {high:g}")
