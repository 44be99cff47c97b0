"""Opening python-can buses from CLI options that are python-can's own (``docs/bus.md``).

:func:`add_bus_arguments` is python-can's ``can.cli.add_bus_arguments``
(``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``,
``--data-bitrate``, ``--timing``, ``--bus-kwargs``, ``--filter``) with the
bench's own parsing where python-can's does not fit, plus ``--config-context``
(``can.Bus``'s ``config_context``: a section of python-can's config file).
:class:`BusOptions` carries all of them; what is not given comes from
python-can's configuration (``can.util.load_config``: ``can.rc``, ``CAN_*``
environment variables, config files), every key of it kept. With nothing
configured at all the bench uses python-can's in-process ``virtual`` bus on a
fresh channel: no root, no kernel CAN, no network.

Filters: a frame reaches a node only if it passes both the node's own
acceptance (the frames it reads, :func:`open_bus`'s ``accepted``) and one of
the user's ``--filter`` s (if any): see :func:`combined_filters`.
"""

from __future__ import annotations

import argparse
import enum
import inspect
import re
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import can
import can.cli

from harness.errors import BusError, BusOptionError
from harness.wire import udp_filter

#: python-can's own IPv4 default group; the namespace recipe routes 224.0.0.0/4 on lo.
UDP_MULTICAST_DEFAULT_CHANNEL = "239.74.163.2"

STANDARD_ID_MASK, EXTENDED_ID_MASK = 0x7FF, 0x1FFF_FFFF

#: keys of python-can's configuration that are BusOptions fields (and their options), not bus kwargs
_FIELD_OPTIONS = {"interface": "-i/--interface", "channel": "-c/--channel", "bitrate": "-b/--bitrate",
                  "fd": "--fd", "data_bitrate": "--data-bitrate", "timing": "--timing", "can_filters": "--filter",
                  "config_context": "--config-context", "context": "--config-context",
                  "bustype": "-i/--interface", "ignore_config": None}

Timing = can.BitTiming | can.BitTimingFd


@dataclass(frozen=True)
class CanFilter:
    """One filter of python-can's ``--filter``: ``ID:MASK`` passes a frame whose id has the bits of
    ``can_id`` under ``can_mask``; ``ID~MASK`` (``inverted``) one whose id does not. ``extended``
    (``ID:MASK:ext`` or ``:std``, or python-can's ``can_filters`` configuration) restricts it to one id
    format; None: both."""

    can_id: int
    can_mask: int
    inverted: bool = False
    extended: bool | None = None

    def matches(self, frame_id: int, is_extended_id: bool) -> bool:
        if self.extended is not None and self.extended != is_extended_id:
            return False
        return ((frame_id ^ self.can_id) & self.can_mask == 0) != self.inverted

    def python_can_filters(self) -> list[dict[str, Any]]:
        """The same filter as python-can's ``can_filters`` entries, which all interfaces apply alike.

        python-can matches ``id & mask == can_id & mask`` only (its own CLI's ``~`` sets SocketCAN's
        CAN_INV_FILTER flag with a mask that makes the software filter of every other interface
        pass everything): an inverted filter is written as the frames that differ from ``can_id`` at
        one bit of the mask, and agree with it on the mask's higher bits (one entry per bit of the mask;
        none if the mask is 0, which no frame fails).
        """
        format_key = {} if self.extended is None else {"extended": self.extended}
        if not self.inverted:
            return [{"can_id": self.can_id, "can_mask": self.can_mask, **format_key}]
        entries, higher = [], 0
        for bit in (1 << n for n in range(28, -1, -1)):
            if self.can_mask & bit:
                entries.append({"can_id": (self.can_id & higher) | (~self.can_id & bit), "can_mask": higher | bit,
                                **format_key})
                higher |= bit
        return entries

    def text(self) -> str:
        """As ``--filter`` takes it (hex, as python-can's tools)."""
        suffix = {None: "", True: ":ext", False: ":std"}[self.extended]
        return f"{self.can_id:X}{'~' if self.inverted else ':'}{self.can_mask:X}{suffix}"

    def describe(self) -> dict[str, object]:
        return {"can_id": self.can_id, "can_mask": self.can_mask, "inverted": self.inverted,
                "extended": self.extended}


_FILTER_TEXT = re.compile(r"(?P<id>[0-9a-fA-F]+)(?P<how>[:~])(?P<mask>[0-9a-fA-F]+)(?::(?P<format>std|ext))?")


def parse_filter(text: str) -> CanFilter:
    """An argparse ``type``: ``ID:MASK`` or ``ID~MASK`` in hex (python-can's), optionally ``:std``/``:ext``."""
    match = _FILTER_TEXT.fullmatch(text)
    if match is None or int(match["id"], 16) > EXTENDED_ID_MASK or int(match["mask"], 16) > EXTENDED_ID_MASK:
        raise argparse.ArgumentTypeError(f"{text!r} is not a filter (ID:MASK or ID~MASK in hex, up to 1FFFFFFF, "
                                         "optionally :std or :ext)")
    extended = {None: None, "std": False, "ext": True}[match["format"]]
    return CanFilter(int(match["id"], 16), int(match["mask"], 16), match["how"] == "~", extended)


def _filters_from_config(value: object) -> tuple[CanFilter, ...]:
    """python-can's ``can_filters`` as the configuration gives it: CanFilter entries (given on the command
    line), python-can's dicts (``CAN_CONFIG``, ``can.rc``) or ``--filter`` text (a config file)."""
    if value is None:
        return ()
    if isinstance(value, str):
        try:
            return tuple(parse_filter(text) for text in value.split())
        except argparse.ArgumentTypeError as err:
            raise BusOptionError(f"can_filters in python-can's configuration: {err}") from None
    filters = []
    for entry in value if isinstance(value, Iterable) else [value]:
        if isinstance(entry, CanFilter):
            filters.append(entry)
        elif (isinstance(entry, Mapping) and isinstance(entry.get("can_id"), int)
              and isinstance(entry.get("can_mask"), int) and entry.get("extended") in (None, True, False)):
            filters.append(CanFilter(entry["can_id"], entry["can_mask"], extended=entry.get("extended")))
        else:
            raise BusOptionError(f"can_filters in python-can's configuration: {entry!r} is not a filter "
                                 "({'can_id': ID, 'can_mask': MASK} and optionally 'extended')")
    return tuple(filters)


def bit_timing(parameters: Iterable[str]) -> Timing:
    """python-can's ``--timing NAME=VALUE ...``: a ``can.BitTiming`` (f_clock, brp, tseg1, tseg2, sjw,
    nof_samples) or, with ``nom_*``/``data_*`` parameters, a ``can.BitTimingFd``; ValueError names what is
    wrong (an unknown, missing or invalid parameter)."""
    values: dict[str, int] = {}
    for text in parameters:
        name, _, value = text.partition("=")
        try:
            values[name] = int(value)
        except ValueError:
            raise ValueError(f"{text!r} is not NAME=INTEGER") from None
    fd = any(name.startswith(("nom_", "data_")) for name in values)
    cls = can.BitTimingFd if fd else can.BitTiming
    accepted = [p for p in inspect.signature(cls).parameters.values() if p.name != "strict"]
    unknown = sorted(set(values) - {p.name for p in accepted})
    missing = [p.name for p in accepted if p.default is inspect.Parameter.empty and p.name not in values]
    names = " ".join(p.name if p.default is inspect.Parameter.empty else f"[{p.name}]" for p in accepted)
    if unknown or missing:
        problem = f"unknown {', '.join(unknown)}" if unknown else f"missing {', '.join(missing)}"
        raise ValueError(f"{problem}; {'CAN FD' if fd else 'classic CAN'} takes {names}")
    return cls(**values, strict=False)  # python-can's own --timing is not strict either


class _TimingAction(argparse.Action):
    """``--timing``: python-can's, without its print, with one error line naming what is wrong."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        try:
            setattr(namespace, self.dest, bit_timing(values))
        except ValueError as err:
            raise argparse.ArgumentError(self, str(err)) from None


def _kwarg_text(name: str, value: object) -> str:
    """``value`` as ``--bus-kwargs NAME=TEXT`` gives it back (python-can's ``cast_from_string``); BusOptionError
    if none does."""
    if isinstance(value, enum.Enum):  # can.BusState: load_config makes it from its name again
        return value.name
    text = str(value)
    if (isinstance(value, (str, int, float)) and re.fullmatch(r"\S*", text)
            and type(can.util.cast_from_string(text)) is type(value) and can.util.cast_from_string(text) == value):
        return text
    raise BusOptionError(f"bus option {name}={value!r} cannot be given to a controller process on its command line "
                         "(--bus-kwargs takes a number, True/False or a word)")


def _jsonable(value: object) -> object:
    if isinstance(value, enum.Enum):
        return value.name
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return repr(value)


@dataclass(frozen=True)
class BusOptions:
    """Everything a python-can bus is opened with (``docs/bus.md``).

    ``bus_kwargs``: the interface's own keyword arguments (``--bus-kwargs``, and every key of python-can's
    configuration that is not one of the fields), a mapping kept as sorted (name, value) pairs.
    ``filters``: the user's ``--filter`` s. ``config_context``: the section of python-can's configuration
    (``--config-context``) that :meth:`resolved` reads.
    """

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    timing: Timing | None = None
    bus_kwargs: tuple[tuple[str, Any], ...] = ()
    filters: tuple[CanFilter, ...] = ()
    config_context: str | None = None

    def __post_init__(self) -> None:
        kwargs = dict(self.bus_kwargs.items() if isinstance(self.bus_kwargs, Mapping) else self.bus_kwargs)
        for name in kwargs:
            if name in _FIELD_OPTIONS:
                where = _FIELD_OPTIONS[name]
                raise BusOptionError(f"bus keyword argument {name!r}: " +
                                     (f"give it as {where}" if where else "not an option of the bench"))
        object.__setattr__(self, "bus_kwargs", tuple(sorted(kwargs.items())))
        object.__setattr__(self, "filters", tuple(self.filters))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusOptions:
        """From :func:`add_bus_arguments`' options (python-can's leave out those not given)."""
        return cls(interface=getattr(args, "interface", None), channel=getattr(args, "channel", None),
                   bitrate=getattr(args, "bitrate", None), fd=getattr(args, "fd", False),
                   data_bitrate=getattr(args, "data_bitrate", None), timing=getattr(args, "timing", None),
                   bus_kwargs=getattr(args, "bus_kwargs", {}), filters=getattr(args, "can_filters", ()),
                   config_context=getattr(args, "config_context", None))

    def _given(self) -> dict[str, Any]:
        """The options given, as python-can's configuration keys."""
        given: dict[str, Any] = {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate,
                                 "fd": self.fd or None, "data_bitrate": self.data_bitrate, "timing": self.timing,
                                 "can_filters": self.filters or None}
        return {**{k: v for k, v in given.items() if v is not None}, **dict(self.bus_kwargs)}

    def resolved(self) -> BusOptions:
        """Fill the gaps from python-can's configuration (``config_context``'s first), every key it gives
        kept; ``virtual`` on a fresh channel if it names no interface."""
        given = self._given()
        try:
            try:
                config = can.util.load_config(config=given, context=self.config_context)
            except can.CanInterfaceNotImplementedError as err:
                if "interface" in given:
                    raise BusOptionError(f"unknown CAN interface {self.interface!r}: {err}") from err
                configured = _configured_interface(self.config_context)
                if configured is not None:
                    name, source = configured
                    raise BusOptionError(f"unknown CAN interface {name!r} in {source}: {err}") from err
                if "channel" in given:
                    raise BusOptionError(f"channel {self.channel!r} needs an interface: give -i/--interface "
                                         "(socketcan, udp_multicast, pcan, ...) or set one in python-can's "
                                         "configuration") from None
                config = can.util.load_config(config={**given, "interface": "virtual"}, context=self.config_context)
        except (ValueError, TypeError) as err:  # python-can's checks of port and state
            raise BusOptionError(f"python-can's configuration: {err}") from err
        config = dict(config)
        interface, channel = config.pop("interface"), config.pop("channel", None)
        if channel is None:
            channel = {"virtual": f"hil-{uuid.uuid4().hex[:12]}",
                       "udp_multicast": UDP_MULTICAST_DEFAULT_CHANNEL}.get(interface)
        bitrate, data_bitrate = config.pop("bitrate", None), config.pop("data_bitrate", None)
        for name, value in (("bitrate", bitrate), ("data_bitrate", data_bitrate)):
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
                raise BusOptionError(f"{name} {value!r} in python-can's configuration is not a bitrate "
                                     "(a positive number of bit/s)")
        timing = config.pop("timing", None)
        if timing is not None and not isinstance(timing, (can.BitTiming, can.BitTimingFd)):
            raise BusOptionError(f"timing {timing!r} in python-can's configuration is not a can.BitTiming or "
                                 "can.BitTimingFd")
        return replace(self, interface=interface, channel=channel, bitrate=bitrate, fd=bool(config.pop("fd", False)),
                       data_bitrate=data_bitrate, timing=timing,
                       filters=_filters_from_config(config.pop("can_filters", None)), bus_kwargs=config)

    def cli_args(self) -> list[str]:
        """The same options as command-line arguments, for a child process (:func:`add_bus_arguments`'
        parser gives back equal options); BusOptionError for a bus kwarg no command line can carry."""
        args = []
        if self.interface:
            args += ["-i", self.interface]
        if self.channel is not None:
            args += ["-c", str(self.channel)]
        if self.bitrate:
            args += ["-b", str(self.bitrate)]
        if self.fd:
            args.append("--fd")
        if self.data_bitrate:
            args += ["--data-bitrate", str(self.data_bitrate)]
        if self.timing is not None:
            args += ["--timing", *(f"{name}={value}" for name, value in self.timing.items())]
        if self.bus_kwargs:
            args += ["--bus-kwargs", *(f"{name}={_kwarg_text(name, value)}" for name, value in self.bus_kwargs)]
        if self.filters:
            args += ["--filter", *(f.text() for f in self.filters)]
        if self.config_context:
            args += ["--config-context", self.config_context]
        return args

    def describe(self) -> dict[str, object]:
        """All of them as JSON values (report.json's ``bus``): the bit timing by its parameters."""
        return {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate, "fd": self.fd,
                "data_bitrate": self.data_bitrate, "timing": None if self.timing is None else dict(self.timing),
                "bus_kwargs": {name: _jsonable(value) for name, value in self.bus_kwargs},
                "filters": [f.describe() for f in self.filters], "config_context": self.config_context}


def _configured_interface(context: str | None = None) -> tuple[str, str] | None:
    """The interface python-can's configuration names, and where (its ``CAN_INTERFACE`` variables or
    its config files, ``context``'s first), if any: an unknown one there is an error, not the ``virtual``
    default."""
    suffix = f"_{context}" if context else ""
    sources = [(f"CAN_INTERFACE{suffix}", lambda: can.util.load_environment_config(context))]
    if context:
        sources += [("CAN_INTERFACE", can.util.load_environment_config),
                    (f"python-can's config file, section [{context}]",
                     lambda: can.util.load_file_config(section=context))]
    sources.append(("python-can's config file", can.util.load_file_config))
    for source, load in sources:
        config = load()
        interface = config.get("interface") or config.get("bustype")
        if interface:
            return interface, source
    return None


def whole_number(minimum: int, what: str) -> Callable[[str], int]:
    """An argparse ``type``: an int of at least ``minimum``, else "'TEXT' is not WHAT"."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return value

    return parse


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus options (``can.cli.add_bus_arguments``, with ``--filter``), its names and dests.

    Where python-can's parsing does not fit the bench, an option of the same name replaces it
    (argparse's ``conflict_handler="resolve"``): ``-i`` takes any name (python-can lists its interfaces as
    choices; an unknown one is the bench's one line, which also looks at python-can's configuration),
    ``-b`` and ``--data-bitrate`` a positive number, ``--timing`` and ``--filter`` print nothing and
    name what is wrong in one line (python-can's print what they parsed; a filter that is not hex was a
    traceback; its ``~`` let every frame through on any interface but SocketCAN). Added:
    ``--config-context`` (``can.Bus``'s ``config_context``). Options not given are left out of the
    namespace, as python-can's.
    """
    can.cli.add_bus_arguments(parser, filter_arg=True,
                              group_title="CAN bus (python-can's options; what is not given comes from python-can's "
                                          "configuration, else the virtual bus; docs/bus.md)")
    group = parser.add_argument_group(conflict_handler="resolve")  # no title: it reads as the same group
    group.add_argument("-i", "--interface", default=argparse.SUPPRESS,
                       help="python-can interface: virtual, socketcan, udp_multicast, pcan, kvaser, vector, slcan, "
                            "gs_usb, ...")
    bitrate = whole_number(1, "a bitrate (a positive number of bit/s)")
    group.add_argument("-b", "--bitrate", type=bitrate, default=argparse.SUPPRESS,
                       help="bitrate in bit/s (the nominal one with --fd)")
    group.add_argument("--data-bitrate", type=bitrate, default=argparse.SUPPRESS,
                       help="CAN FD data-phase bitrate in bit/s")
    group.add_argument("--timing", nargs="+", action=_TimingAction, default=argparse.SUPPRESS, metavar="NAME=VALUE",
                       help="bit timing instead of a bitrate: f_clock brp tseg1 tseg2 sjw [nof_samples], or for CAN "
                            "FD f_clock nom_brp nom_tseg1 nom_tseg2 nom_sjw data_brp data_tseg1 data_tseg2 data_sjw")
    group.add_argument("--filter", dest="can_filters", nargs="+", type=parse_filter, default=argparse.SUPPRESS,
                       metavar="ID:MASK",
                       help="receive only frames with id & MASK == ID & MASK (ID~MASK: !=), in hex; :std or :ext "
                            "after it for one id format. A frame must pass one of them and the bench's own filter")
    group.add_argument("--config-context", default=argparse.SUPPRESS, metavar="CONTEXT",
                       help="read python-can's configuration for CONTEXT: its config file's [CONTEXT] section and "
                            "CAN_*_CONTEXT variables first")


@dataclass(frozen=True)
class FrameId:
    """A frame a bus accepts, by id alone (``open_bus`` takes a :class:`harness.wire.codec.Frame` as well)."""

    frame_id: int
    is_extended_id: bool = False


def echoes_own(bus) -> bool:
    """Whether ``bus`` returns the frames sent on it to its sender (python-can's udp_multicast does); a
    wrapper (the fault layer) is asked about the bus it ``wraps``."""
    return type(getattr(bus, "wrapped", bus)).__name__ == "UdpMulticastBus"


def combined_filters(accepted: Sequence | None, filters: Sequence[CanFilter]) -> tuple[list | None, list[dict] | None]:
    """The frames a node's bus takes: those that pass both its own acceptance and one of the user's
    ``filters`` (if any). Returns the accepted frames that pass the user's filters (None: the node takes
    any frame) and python-can's ``can_filters`` for that (None: no filter at all).

    The node's own acceptance is exact ids, so the two combine as those ids that one of the user's
    filters passes. BusOptionError if nothing would pass: python-can reads an empty filter list as no
    filter (every frame).
    """
    if accepted is None:
        if not filters:
            return None, None
        entries = [entry for f in filters for entry in f.python_can_filters()]
        if not entries:
            raise BusOptionError(f"--filter {' '.join(f.text() for f in filters)} passes no frame at all")
        return None, entries
    kept = [frame for frame in accepted
            if not filters or any(f.matches(frame.frame_id, frame.is_extended_id) for f in filters)]
    if accepted and not kept:
        ids = ", ".join(f"{frame.frame_id:X}" for frame in accepted)
        raise BusOptionError(f"--filter {' '.join(f.text() for f in filters)} passes none of the frames this node "
                             f"reads ({ids})")
    return kept, [{"can_id": frame.frame_id, "can_mask": EXTENDED_ID_MASK if frame.is_extended_id else STANDARD_ID_MASK,
                   "extended": frame.is_extended_id} for frame in kept]


def open_bus(options: BusOptions, accepted: Iterable | None = None, *, own: Iterable | None = None) -> can.BusABC:
    """Open a resolved bus that delivers only the ``accepted`` frames (all if None): anything with
    ``frame_id`` and ``is_extended_id``, e.g. :class:`harness.wire.codec.Frame` or :class:`FrameId`; and of
    those, only the ones that pass the user's filters (:func:`combined_filters`).

    Every option is passed to ``can.Bus`` (``ignore_config``: :meth:`BusOptions.resolved` read python-can's
    configuration already). The filter also drops the echo of a node's own frames on interfaces that
    return them to the sender (udp_multicast). On udp_multicast the node's own acceptance is also given to
    the kernel (:mod:`harness.wire.udp_filter`), as SocketCAN's is.

    ``own`` (instead of ``accepted``): the frames this node sends. The bus delivers every frame (that the
    user's filters pass), but on udp_multicast the kernel drops those ids (their echo), so that the node
    sees, and can count, every other node's frames.
    """
    kept, can_filters = combined_filters(None if accepted is None else list(accepted), options.filters)
    kwargs: dict[str, object] = {**dict(options.bus_kwargs), "interface": options.interface,
                                 "channel": options.channel, "ignore_config": True}
    if options.bitrate:
        kwargs["bitrate"] = options.bitrate
    kwargs["fd"] = options.fd  # always: python-can's udp_multicast opens in FD mode unless told otherwise
    if options.data_bitrate:
        kwargs["data_bitrate"] = options.data_bitrate
    if options.timing is not None:
        kwargs["timing"] = options.timing
    if can_filters is not None:
        kwargs["can_filters"] = can_filters
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as err:
        raise BusError(f"cannot open CAN bus {options.interface}:{options.channel}: {err}") from err
    if options.interface == "udp_multicast":
        if kept is not None:
            udp_filter.attach(bus, kept)
        elif own is not None:
            udp_filter.attach(bus, own, reject=True)
    return bus
