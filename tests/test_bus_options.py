"""Every python-can bus option (harness.wire.bus, docs/bus.md): parsed, filled from python-can's configuration
with every key kept, passed on to can.Bus, given to a child process whole, reported; user filters on a
virtual bus in this process. Nothing here leaves this process (no udp_multicast, no kernel CAN)."""

from __future__ import annotations

import argparse
import json
import os
import uuid
from pathlib import Path

import can
import pytest

from harness import cli
from harness.errors import BusError, BusOptionError
from harness.wire.bus import (UDP_MULTICAST_DEFAULT_CHANNEL, BusOptions, CanFilter, FrameId, add_bus_arguments,
                              open_bus, parse_filter)

FD_TIMING = ("f_clock=80_000_000 nom_brp=1 nom_tseg1=119 nom_tseg2=40 nom_sjw=40 "
             "data_brp=1 data_tseg1=29 data_tseg2=10 data_sjw=10").split()


@pytest.fixture
def config_home(tmp_path, monkeypatch) -> Path:
    """No python-can configuration but what a test writes: no CAN_* variables, HOME a fresh folder (python-can
    reads ~/can.conf, ~/.can, ~/.canrc there, as /etc/can.conf, which this machine must not have)."""
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf configures python-can on this machine")
    for name in [name for name in os.environ if name.startswith("CAN_")]:
        monkeypatch.delenv(name)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setattr(can, "rc", {})
    return home


def parse(*args: str) -> BusOptions:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return BusOptions.from_args(parser.parse_args(list(args)))


def test_each_option_is_parsed():
    options = parse("-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--fd", "--data-bitrate", "2000000",
                    "--timing", *FD_TIMING, "--bus-kwargs", "auto_reset=True", "serial=1234", "app_name=Bench",
                    "--filter", "100:7F0", "200~7FF", "18FF0000:1FFF0000:ext", "--config-context", "bench")
    assert (options.interface, options.channel, options.bitrate, options.fd, options.data_bitrate) == (
        "pcan", "PCAN_USBBUS1", 500_000, True, 2_000_000)
    assert options.timing == can.BitTimingFd(f_clock=80_000_000, nom_brp=1, nom_tseg1=119, nom_tseg2=40, nom_sjw=40,
                                             data_brp=1, data_tseg1=29, data_tseg2=10, data_sjw=10)
    assert dict(options.bus_kwargs) == {"auto_reset": True, "serial": 1234, "app_name": "Bench"}
    assert options.filters == (CanFilter(0x100, 0x7F0), CanFilter(0x200, 0x7FF, inverted=True),
                               CanFilter(0x18FF0000, 0x1FFF0000, extended=True))
    assert options.config_context == "bench"
    classic = parse("--timing", "f_clock=8000000", "brp=1", "tseg1=5", "tseg2=2", "sjw=1").timing
    assert classic == can.BitTiming(f_clock=8_000_000, brp=1, tseg1=5, tseg2=2, sjw=1)
    assert parse() == BusOptions()


def test_nothing_configured_is_virtual_on_a_fresh_channel_and_udp_multicast_gets_the_benchs_group(config_home):
    first, second = BusOptions().resolved(), BusOptions().resolved()
    assert first.interface == "virtual" and first.channel.startswith("hil-") and first.channel != second.channel
    assert first.resolved() == first  # resolving again changes nothing (the bench resolves twice)
    assert BusOptions(interface="udp_multicast").resolved().channel == UDP_MULTICAST_DEFAULT_CHANNEL


def test_every_key_of_python_cans_config_file_is_passed_on_to_the_bus(config_home, monkeypatch):
    (config_home / "can.conf").write_text(
        "[default]\ninterface = virtual\nchannel = from-file\nbitrate = 250000\nfd = True\ndata_bitrate = 2000000\n"
        "receive_own_messages = True\napp_name = Bench\nstate = PASSIVE\n"
        "f_clock = 8000000\nbrp = 1\ntseg1 = 5\ntseg2 = 2\nsjw = 1\nnof_samples = 1\n")
    options = parse("-b", "500000").resolved()  # the command line wins over the file
    assert (options.interface, options.channel, options.bitrate, options.fd, options.data_bitrate) == (
        "virtual", "from-file", 500_000, True, 2_000_000)
    assert options.timing == can.BitTiming(f_clock=8_000_000, brp=1, tseg1=5, tseg2=2, sjw=1)
    assert dict(options.bus_kwargs) == {"receive_own_messages": True, "app_name": "Bench", "state": can.BusState.PASSIVE,
                                        "f_clock": 8_000_000, "brp": 1, "tseg1": 5, "tseg2": 2, "sjw": 1, "nof_samples": 1}
    opened = {}

    def fake_bus(**kwargs):
        opened.update(kwargs)
        raise can.CanInitializationError("not opened")

    monkeypatch.setattr(can, "Bus", fake_bus)
    with pytest.raises(BusError, match="not opened"):
        open_bus(options)
    assert opened == {"interface": "virtual", "channel": "from-file", "bitrate": 500_000, "fd": True,
                      "data_bitrate": 2_000_000, "timing": options.timing, "ignore_config": True,
                      **dict(options.bus_kwargs)}


def test_environment_variables_and_a_config_context_select_their_values(config_home, monkeypatch):
    (config_home / ".canrc").write_text("[default]\ninterface = virtual\nchannel = default-section\nbitrate = 125000\n"
                                        "[bench]\nchannel = bench-section\n")
    assert BusOptions().resolved().channel == "default-section"
    bench = parse("--config-context", "bench").resolved()
    assert (bench.interface, bench.channel, bench.bitrate) == ("virtual", "bench-section", 125_000)  # [default] fills
    monkeypatch.setenv("CAN_CHANNEL_bench", "bench-variable")  # the context's variable beats its section
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"app_name": "from-json", "bitrate": 1_000_000}))
    bench = parse("--config-context", "bench").resolved()
    assert (bench.channel, bench.bitrate, dict(bench.bus_kwargs)) == ("bench-variable", 1_000_000,
                                                                      {"app_name": "from-json"})
    assert BusOptions().resolved().channel == "default-section"  # without the context, neither applies


def test_an_unknown_interface_in_a_contexts_section_is_one_line_naming_it(config_home):
    (config_home / "can.conf").write_text("[bench]\ninterface = bogus\n")
    assert BusOptions().resolved().interface == "virtual"
    with pytest.raises(BusOptionError, match=r"unknown CAN interface 'bogus' in python-can's config file, "
                                             r"section \[bench\]"):
        parse("--config-context", "bench").resolved()


@pytest.mark.parametrize(("config", "expected"), [
    ('{"bitrate": "fast"}', "bitrate 'fast' in python-can's configuration is not a bitrate"),
    ('{"can_filters": [{"can_id": "x"}]}', "can_filters in python-can's configuration: {'can_id': 'x'} is not a filter"),
    ('{"ignore_config": true}', "bus keyword argument 'ignore_config': not an option of the bench"),
])
def test_configuration_the_bench_cannot_use_is_one_error(config_home, monkeypatch, config, expected):
    monkeypatch.setenv("CAN_CONFIG", config)
    with pytest.raises(BusOptionError, match=expected):
        BusOptions().resolved()


def test_cli_args_give_a_child_process_the_same_options(config_home):
    given = parse("-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--fd", "--data-bitrate", "2000000",
                  "--timing", *FD_TIMING, "--bus-kwargs", "auto_reset=True", "serial=1234", "offset=-1.5",
                  "--filter", "100:7F0", "200~7FF", "18FF0000:1FFF0000:std", "--config-context", "bench")
    assert parse(*given.cli_args()) == given
    # resolved from a config file that the child does not read: the command line alone carries it all
    conf = config_home / "can.conf"
    conf.write_text("[bench]\ninterface = virtual\nstate = ACTIVE\nreceive_own_messages = False\nf_clock = 8000000\n"
                    "brp = 1\ntseg1 = 5\ntseg2 = 2\nsjw = 1\nnof_samples = 1\n")
    resolved = parse("--config-context", "bench", "--filter", "7FF:7FF").resolved()
    assert resolved.timing is not None and dict(resolved.bus_kwargs)["state"] is can.BusState.ACTIVE
    conf.unlink()
    assert parse(*resolved.cli_args()).resolved() == resolved


@pytest.mark.parametrize("value", [[0, 1], "two words", "007", 1e-5])
def test_a_bus_kwarg_no_command_line_carries_is_an_error_not_dropped(value):
    with pytest.raises(BusOptionError, match="cannot be given to a controller process on its command line"):
        BusOptions(interface="vector", bus_kwargs={"x": value}).cli_args()


def test_describe_reports_every_option_as_json(config_home):
    options = parse("-i", "virtual", "-c", "d", "--fd", "--timing", *FD_TIMING, "--bus-kwargs", "state=ERROR",
                    "--filter", "100~7F0:ext").resolved()
    described = json.loads(json.dumps(options.describe()))
    assert described == {"interface": "virtual", "channel": "d", "bitrate": None, "fd": True, "data_bitrate": None,
                         "timing": dict(options.timing), "bus_kwargs": {"state": "ERROR"},
                         "filters": [{"can_id": 0x100, "can_mask": 0x7F0, "inverted": True, "extended": True}],
                         "config_context": None}
    assert described["timing"]["nom_tseg1"] == 119


def _arrivals(receiver: can.BusABC, sender: can.BusABC, frames: list[tuple[int, bool]],
              last: tuple[int, bool]) -> list[tuple[int, bool]]:
    """The frames ``receiver`` delivers of ``frames`` then ``last`` (a frame it must deliver: the end)."""
    for frame_id, extended in [*frames, last]:
        sender.send(can.Message(arbitration_id=frame_id, is_extended_id=extended, data=b""))
    arrived = []
    while (message := receiver.recv(timeout=5.0)) is not None:
        arrived.append((message.arbitration_id, message.is_extended_id))
        if arrived[-1] == last:
            return arrived
    raise AssertionError(f"the last frame never arrived; before it: {arrived}")


def _virtual(*filters: str) -> BusOptions:
    return BusOptions(interface="virtual", channel=f"filters-{uuid.uuid4().hex[:8]}",
                      filters=[parse_filter(text) for text in filters])


def test_a_user_filter_filters_frames_on_a_virtual_bus():
    options = _virtual("100:7F0", "18FF0000:1FFF0000:ext")
    receiver, sender = open_bus(options), open_bus(BusOptions(interface="virtual", channel=options.channel))
    try:
        sent = [(0x100, False), (0x110, False), (0x10F, True), (0x18FF1234, True), (0x18FE1234, True), (0x200, False)]
        assert _arrivals(receiver, sender, sent, (0x10A, False)) == [(0x100, False), (0x10F, True), (0x18FF1234, True),
                                                                     (0x10A, False)]
    finally:
        receiver.shutdown()
        sender.shutdown()


def test_an_inverted_filter_passes_every_other_id_on_any_interface():
    """python-can's own ``~`` let every frame through a virtual bus; the bench writes it as plain filters."""
    options = _virtual("123~7F0")
    receiver, sender = open_bus(options), open_bus(BusOptions(interface="virtual", channel=options.channel))
    try:
        every = [(frame_id, False) for frame_id in range(0x7FF)]
        arrived = _arrivals(receiver, sender, every, (0x7FF, False))
        assert arrived == [(i, False) for i in range(0x7FF) if i & 0x7F0 != 0x120] + [(0x7FF, False)]
    finally:
        receiver.shutdown()
        sender.shutdown()


def test_a_frame_must_pass_both_the_nodes_own_filter_and_the_users():
    options = _virtual("100:7F0")
    accepted = [FrameId(0x100), FrameId(0x105), FrameId(0x200)]
    receiver, sender = open_bus(options, accepted), open_bus(BusOptions(interface="virtual", channel=options.channel))
    try:
        sent = [(0x100, False), (0x101, False), (0x200, False), (0x100, True)]
        assert _arrivals(receiver, sender, sent, (0x105, False)) == [(0x100, False), (0x105, False)]
    finally:
        receiver.shutdown()
        sender.shutdown()
    with pytest.raises(BusOptionError, match=r"--filter 300:7F0 passes none of the frames this node reads \(100, 105"):
        open_bus(_virtual("300:7F0"), accepted)
    with pytest.raises(BusOptionError, match="--filter 0~0 passes no frame at all"):
        open_bus(_virtual("0~0"))


@pytest.mark.parametrize(("args", "expected"), [
    (["--bus-kwargs", "app name=x"], "argument --bus-kwargs: Unable to parse bus keyword argument 'app name=x'"),
    (["--timing", "f_clock=8000000", "brp=1"], "argument --timing: missing tseg1, tseg2, sjw; classic CAN takes "
                                               "f_clock brp tseg1 tseg2 sjw [nof_samples]"),
    (["--timing", "f_clock=8M"], "argument --timing: 'f_clock=8M' is not NAME=INTEGER"),
    (["--timing", "f_clock=8000000", "brp=0", "tseg1=5", "tseg2=2", "sjw=1"],
     "argument --timing: bitrate prescaler (=0) must be in [1...64]."),
    (["--filter", "zz:7FF"], "argument --filter: 'zz:7FF' is not a filter (ID:MASK or ID~MASK in hex"),
    (["--filter", "100"], "argument --filter: '100' is not a filter"),
    (["--data-bitrate", "0"], "argument --data-bitrate: '0' is not a bitrate (a positive number of bit/s)"),
])
def test_bad_option_text_is_one_clear_line_exit_2(capsys, args, expected):
    with pytest.raises(SystemExit) as exited:
        cli.main(["controller", "--strategy", "clamp", *args])
    assert exited.value.code == 2
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if "error" in line]
    assert len(errors) == 1 and expected in errors[0] and "Traceback" not in captured.err, captured.err
    assert captured.out == ""  # python-can's own --timing and --filter print what they parsed


def test_a_bench_option_given_as_a_bus_kwarg_is_one_line_exit_2(tmp_path, capsys, config_home):
    out = tmp_path / "out"
    code = cli.main(["run", "espina_table2_no_load", "--strategy", "clamp", "--out", str(out),
                     "--bus-kwargs", "bitrate=500000"])
    assert code == 2
    assert capsys.readouterr().err == "hil: error: bus keyword argument 'bitrate': give it as -b/--bitrate\n"
    assert not out.exists()
