"""What the clock and the bus did during a run: the bench's timing report.

* tick lateness: how late each tick started after its absolute deadline
  (realtime only); an overrun is a period whose work ended after the *next*
  deadline, i.e. a lost period;
* loop latency: from sending the feedback frame k to receiving the answer
  that echoes k (both modes; in lockstep it is the round trip); against an
  ECU without an echo, to the first command after it (``latency_definition``
  says which);
* command accounting (realtime): late (arrived after the tick at which it was
  due), missing (never arrived), duplicate, out of order;
* bus load: frames and bits per second of scenario time, with worst-case bit
  stuffing for classic CAN, ``55 + 10 n`` bits for n data bytes with an
  11-bit id and ``80 + 10 n`` with a 29-bit one, including the 3-bit
  interframe space (Davis et al., "Controller Area
  Network (CAN) schedulability analysis", 2007, eq (4) with the interframe
  space), against the configured bitrate (1 Mbit/s assumed if none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.analysis.chunks import CHUNK_ROWS, Column, finite_peak, percentiles

NOMINAL_BITRATE_BIT_S = 1_000_000


def not_held(summary: dict[str, object], max_overruns_pct: float | None,
             max_tick_lateness_s: float | None) -> str | None:
    """Why a realtime run's timing (its :meth:`TimingRecorder.summary`) was not held against the scenario's
    budget (``[scenario] max_overruns_pct``, ``max_tick_lateness_s``: the 99th percentile), or None."""
    reasons = []
    periods, overruns = summary["periods"], summary["overruns"]
    if max_overruns_pct is not None and periods and 100.0 * overruns / periods > max_overruns_pct:
        reasons.append(f"{overruns} of {periods} periods overran, more than {max_overruns_pct:g} %")
    p99 = summary["tick_lateness_s"]["p99"]
    if max_tick_lateness_s is not None and not p99 <= max_tick_lateness_s:  # NaN: no tick measured
        reasons.append(f"the ticks' p99 lateness was {p99 * 1e3:.3g} ms, more than {max_tick_lateness_s * 1e3:g} ms")
    return "; ".join(reasons) or None


def classic_frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length of a classic frame with ``dlc`` bytes, interframe space included: ``55 + 10 n`` with
    an 11-bit id, ``80 + 10 n`` with a 29-bit one (Davis et al. eq (4): 67 + 8n + floor((54 + 8n - 1) / 4)
    bits, the same at n = 0 .. 8)."""
    return (80 if extended else 55) + 10 * dlc


def _percentiles(values: Column, rows: int = CHUNK_ROWS) -> dict[str, float]:
    """The finite samples' median, 99th percentile (``np.percentile``'s, linear) and maximum.

    A column held in memory (an ndarray) is ranked whole; a long run's column (read from the trace's
    spill) ``rows`` at a time, with the same results to the last bit
    (``harness.analysis.chunks.percentiles``). Memory bound, whatever the column's length: a chunk, its sort
    keys and masks, a 65,536-bin histogram and at most a chunk of samples collected for each of the (up to
    4) ranks: 8 MB at the default 65,536 rows (5 MB measured).
    """
    if not isinstance(values, np.ndarray):
        p50, p99 = percentiles(values, [50, 99], rows)
        return {"p50": float(p50), "p99": float(p99), "max": finite_peak(values, rows=rows)}
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(values.max())}


@dataclass
class TimingRecorder:
    """Per-tick timing of one run; ``summary()`` is the report's ``timing`` object.

    ``lateness_s`` and ``latency_s`` are the trace's timing columns (rows of
    its ring: tick k at ``k % capacity``), which the rerun recorder also
    reads; the summary takes the run's whole columns (a long run's a chunk at a time:
    :func:`_percentiles`).
    """

    period_s: float
    mode: str
    lateness_s: np.ndarray
    latency_s: np.ndarray
    overruns: int = 0
    late_commands: int = 0
    duplicate_commands: int = 0
    out_of_order_commands: int = 0
    bad_commands: int = 0   # beyond what the plant can apply (harness.loop.side.LoopSide.step)
    frames: int = 0
    bits: int = 0
    wall_s: float = math.nan
    latency_definition: str = "from feedback frame k to the answer that echoes k"

    def count_frame(self, dlc: int, extended: bool = False) -> None:
        self.frames += 1
        self.bits += classic_frame_bits(dlc, extended)

    def summary(self, periods: int, missing_commands: int, bitrate_bit_s: int | None, lateness_s: Column,
                latency_s: Column) -> dict[str, object]:
        simulated_s = periods * self.period_s
        frames_per_s = self.frames / simulated_s if simulated_s else math.nan
        bits_per_s = self.bits / simulated_s if simulated_s else math.nan
        bitrate = bitrate_bit_s or NOMINAL_BITRATE_BIT_S
        return {
            "mode": self.mode,
            "periods": periods,
            "wall_s": self.wall_s,
            "tick_lateness_s": _percentiles(lateness_s),
            "overruns": self.overruns,
            "loop_latency_s": _percentiles(latency_s),
            "latency_definition": self.latency_definition,
            "late_commands": self.late_commands,
            "missing_commands": missing_commands,
            "duplicate_commands": self.duplicate_commands,
            "out_of_order_commands": self.out_of_order_commands,
            "bad_commands": self.bad_commands,
            "frames_per_s": frames_per_s,
            "bits_per_s": bits_per_s,
            "bus_load_pct": 100.0 * bits_per_s / bitrate,
            "bitrate_bit_s": bitrate,
            "bitrate_assumed": bitrate_bit_s is None,
        }
