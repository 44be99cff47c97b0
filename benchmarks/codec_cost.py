"""The codec's per-call cost on the control path: the bench-only ``BenchCodec`` of an earlier commit
(``harness/codec.py`` at ``--before``, 1c2677f by default) against ``harness.wire.codec.Codec``, and
``copy.deepcopy`` of a can.Message against a FastMessage.

Encode and decode of the bench's Feedback, Command and ControllerTelemetry (the frames of every
control period). Each repeat times a batch of ``--batch`` calls of one case with
``time.perf_counter_ns``; the cases are interleaved (every case once per repeat, in an order that
rotates) so that they share the machine's noise; per-call cost is median [min] over the repeats.
The ratio new/old is taken repeat by repeat and its median printed.

    .venv/bin/python benchmarks/codec_cost.py --repeat 200 --batch 500
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can
from _common import ROOT

DBC_PATH = ROOT / "dbc" / "hil_bench.dbc"

#: message name: (BenchCodec attribute, physical values of a typical control period)
MESSAGES = {
    "Feedback": ("feedback", {"Speed": 104.719, "Iq": 1.234, "Id": -0.052, "Counter": 17}),
    "Command": ("command", {"TorqueRef": 0.61803, "ControllerState": 1, "CounterEcho": 17}),
    "ControllerTelemetry": ("telemetry", {"Integrator": 0.5123, "UnsaturatedOutput": 0.7071, "Saturated": 0,
                                          "Strategy": 3, "CounterEcho": 17}),
}


def per_call_ns(call: Callable[[], object], batch: int) -> float:
    start = time.perf_counter_ns()
    for _ in range(batch):
        call()
    return (time.perf_counter_ns() - start) / batch


def old_bench_codec(revision: str):
    """``BenchCodec`` as ``harness/codec.py`` had it at ``revision`` (loaded from git, not installed)."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{revision}:harness/codec.py"], capture_output=True,
                            text=True)
    if source.returncode != 0:
        raise SystemExit(f"benchmark: no harness/codec.py at {revision}: {source.stderr.strip()}")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "codec_before.py"
        path.write_text(source.stdout)
        spec = importlib.util.spec_from_file_location("codec_before", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module.BenchCodec(DBC_PATH)


def cases(revision: str) -> dict[str, Callable[[], object]]:
    """name -> a call; the names pair ``old``/``new`` cases as ``<what> old`` and ``<what> new``."""
    from harness.wire.codec import Codec, FastMessage

    codec = Codec(DBC_PATH)
    old_codec = old_bench_codec(revision)
    timed: dict[str, Callable[[], object]] = {}
    for name, (attribute, values) in MESSAGES.items():
        new = codec.frame(name)
        new_msg = new.encode(values)
        timed[f"encode {name} new"] = lambda new=new, values=values: new.encode(values)
        timed[f"decode {name} new"] = lambda new=new, msg=new_msg: new.decode(msg)
        old = getattr(old_codec, attribute)
        old_msg = old.encode(values)
        if bytes(old_msg.data) != bytes(new_msg.data) or old.decode(old_msg) != new.decode(new_msg):
            raise SystemExit(f"benchmark: the two codecs disagree on {name}")
        timed[f"encode {name} old"] = lambda old=old, values=values: old.encode(values)
        timed[f"decode {name} old"] = lambda old=old, msg=old_msg: old.decode(msg)
    sample = codec.frame("Feedback").encode(MESSAGES["Feedback"][1])
    plain = can.Message(arbitration_id=sample.arbitration_id, is_extended_id=False, data=bytes(sample.data))
    if not isinstance(sample, FastMessage) or not sample.equals(plain, timestamp_delta=None):
        raise SystemExit("benchmark: Frame.encode does not give a FastMessage equal to its can.Message")
    timed["deepcopy (can.Message | FastMessage) old"] = lambda: copy.deepcopy(plain)
    timed["deepcopy (can.Message | FastMessage) new"] = lambda: copy.deepcopy(sample)
    return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200, help="timed batches per case (200)")
    parser.add_argument("--batch", type=int, default=500, help="calls per timed batch (500)")
    parser.add_argument("--before", default="1c2677f", help="the commit whose BenchCodec is 'old' (1c2677f)")
    args = parser.parse_args()

    timed = cases(args.before)
    names = list(timed)
    samples: dict[str, list[float]] = {name: [] for name in names}
    for name in names:  # warm up
        per_call_ns(timed[name], args.batch)
    for repeat in range(args.repeat):
        shift = repeat % len(names)
        for name in names[shift:] + names[:shift]:
            samples[name].append(per_call_ns(timed[name], args.batch))

    print(f"per-call cost, ns: median [min] of {args.repeat} interleaved batches of {args.batch} calls; "
          f"Python {sys.version.split()[0]}, python-can {can.__version__}")
    print(f"{'case':<36}{'old (BenchCodec / can.Message)':>32}{'new (Codec / FastMessage)':>30}{'new/old':>10}")
    whats = dict.fromkeys(name.rsplit(" ", 1)[0] for name in names)
    for what in whats:
        new = samples[f"{what} new"]
        old = samples.get(f"{what} old")
        new_text = f"{statistics.median(new):,.0f} [{min(new):,.0f}]"
        if old is None:
            print(f"{what:<36}{'-':>32}{new_text:>30}{'-':>10}")
            continue
        ratio = statistics.median(n / o for n, o in zip(new, old, strict=True))
        old_text = f"{statistics.median(old):,.0f} [{min(old):,.0f}]"
        print(f"{what:<36}{old_text:>32}{new_text:>30}{ratio:>10.2f}")


if __name__ == "__main__":
    main()
