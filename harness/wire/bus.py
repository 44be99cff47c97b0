"""Opening python-can buses from CLI options that mirror python-can's own tools.

``-i/--interface``, ``-c/--channel``, ``-b/--bitrate`` and ``--fd`` as in
``python -m can.logger``; what is not given comes from python-can's config
files and ``CAN_*`` environment variables (``can.util.load_config``). With
nothing configured at all the bench uses python-can's in-process ``virtual``
bus on a fresh channel: no root, no kernel CAN, no network.
"""

from __future__ import annotations

import argparse
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import can

from harness.errors import BusError, BusOptionError
from harness.wire import udp_filter

#: python-can's own IPv4 default group; the namespace recipe routes 224.0.0.0/4 on lo.
UDP_MULTICAST_DEFAULT_CHANNEL = "239.74.163.2"


@dataclass(frozen=True)
class BusOptions:
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    fd: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusOptions:
        return cls(interface=args.interface, channel=args.channel, bitrate=args.bitrate, fd=args.fd)

    def resolved(self) -> BusOptions:
        """Fill the gaps from python-can's configuration; ``virtual`` if none."""
        given = {k: v for k, v in (("interface", self.interface), ("channel", self.channel),
                                   ("bitrate", self.bitrate)) if v is not None}
        try:
            config = can.util.load_config(config=given)
        except can.CanInterfaceNotImplementedError as err:
            if "interface" in given:
                raise BusOptionError(f"unknown CAN interface {self.interface!r}: {err}") from err
            configured = _configured_interface()
            if configured is not None:
                name, source = configured
                raise BusOptionError(f"unknown CAN interface {name!r} in {source}: {err}") from err
            if "channel" in given:
                raise BusOptionError(f"channel {self.channel!r} needs an interface: give -i/--interface "
                               "(socketcan, udp_multicast, pcan, ...) or set one in python-can's configuration")
            config = {"interface": "virtual"}
        interface = config["interface"]
        channel = config.get("channel")
        if channel is None:
            channel = {"virtual": f"hil-{uuid.uuid4().hex[:12]}",
                       "udp_multicast": UDP_MULTICAST_DEFAULT_CHANNEL}.get(interface)
        return replace(self, interface=interface, channel=channel, bitrate=config.get("bitrate", self.bitrate),
                       fd=self.fd or bool(config.get("fd", False)))

    def cli_args(self) -> list[str]:
        """The same options as command-line arguments, for a child process."""
        args = []
        if self.interface:
            args += ["-i", self.interface]
        if self.channel:
            args += ["-c", str(self.channel)]
        if self.bitrate:
            args += ["-b", str(self.bitrate)]
        if self.fd:
            args.append("--fd")
        return args

    def describe(self) -> dict[str, object]:
        return {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate, "fd": self.fd}


def _configured_interface() -> tuple[str, str] | None:
    """The interface python-can's configuration names, and where (its ``CAN_INTERFACE`` variable or
    its config files), if any: an unknown one there is an error, not the ``virtual`` default."""
    for source, load in (("CAN_INTERFACE", can.util.load_environment_config),
                         ("python-can's config file", can.util.load_file_config)):
        interface = load().get("interface")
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
    group = parser.add_argument_group("CAN bus (as python-can's tools; default: python-can config, else virtual)")
    group.add_argument("-i", "--interface", help="python-can interface: virtual, socketcan, udp_multicast, pcan, ...")
    group.add_argument("-c", "--channel", help="channel: vcan0, can0, a multicast group, PCAN_USBBUS1, ...")
    group.add_argument("-b", "--bitrate", type=whole_number(1, "a bitrate (a positive number of bit/s)"),
                       help="bitrate in bit/s (hardware interfaces)")
    group.add_argument("--fd", action="store_true", help="open the bus in CAN FD mode")


@dataclass(frozen=True)
class FrameId:
    """A frame a bus accepts, by id alone (``open_bus`` takes a :class:`harness.wire.codec.Frame` as well)."""

    frame_id: int
    is_extended_id: bool = False


def echoes_own(bus) -> bool:
    """Whether ``bus`` returns the frames sent on it to its sender (python-can's udp_multicast does); a
    wrapper (the fault layer) is asked about the bus it ``wraps``."""
    return type(getattr(bus, "wrapped", bus)).__name__ == "UdpMulticastBus"


def open_bus(options: BusOptions, accepted: Iterable | None = None, *, own: Iterable | None = None) -> can.BusABC:
    """Open a resolved bus that delivers only the ``accepted`` frames (all if None): anything with
    ``frame_id`` and ``is_extended_id``, e.g. :class:`harness.wire.codec.Frame` or :class:`FrameId`.

    The filter also drops the echo of a node's own frames on interfaces that
    return them to the sender (udp_multicast). On udp_multicast it is also
    given to the kernel (:mod:`harness.wire.udp_filter`), as SocketCAN's is.

    ``own`` (instead of ``accepted``): the frames this node sends. The bus delivers every frame, but on
    udp_multicast the kernel drops those ids (their echo), so that the node sees, and can count, every
    other node's frames.
    """
    kwargs: dict[str, object] = {"interface": options.interface, "channel": options.channel}
    if options.bitrate:
        kwargs["bitrate"] = options.bitrate
    kwargs["fd"] = options.fd  # always: python-can's udp_multicast opens in FD mode unless told otherwise
    if accepted is not None:
        accepted = list(accepted)
        kwargs["can_filters"] = [{"can_id": f.frame_id, "can_mask": 0x1FFFFFFF if f.is_extended_id else 0x7FF,
                                  "extended": f.is_extended_id} for f in accepted]
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise BusError(f"cannot open CAN bus {options.interface}:{options.channel}: {err}") from err
    if options.interface == "udp_multicast":
        if accepted is not None:
            udp_filter.attach(bus, accepted)
        elif own is not None:
            udp_filter.attach(bus, own, reject=True)
    return bus
