"""The number systems a controller can run in: floating point, or the FPGA's fixed-point words.

Ghoshal and John run their controllers on an FPGA with 16-bit words where
1 pu = 0x3FFF = 5 V at the DAC (Section I), and Fig. 2 shows what that word
does to a saturated PI: its output rolls over. :class:`FixedPoint` computes
as that hardware does:

* a signal is a two's-complement word of ``word_bits``; one least
  significant bit is ``one_pu_v / one_pu_code`` volts (5 V / 16383 =
  0.305 mV by default);
* an input beyond the word saturates (an ADC clips), everything computed
  wraps modulo 2^word_bits, as a hardware adder does;
* a gain is a coefficient with ``coefficient_fraction_bits`` fraction bits
  (round(K 2^f)) in a register of twice the word; a product is exact and
  then shifted right by f (an arithmetic shift: it rounds toward minus
  infinity), then wrapped to the word. Every intermediate result is a word:
  an anti-windup term such as K_lim (y - y') wraps too once it exceeds the
  word (K_lim = 10 on a 16-bit word: an excess beyond 1 V), as it would in
  a datapath of that width.

:class:`FloatingPoint` is the same interface in double precision (the
paper's MATLAB), with nothing quantised and nothing wrapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FixedPointFormat:
    """A fixed-point number system (Ghoshal & John, Section I: 16 bit, 1 pu = 3FFFh = 5 V).

    ==========================  ====  =======================================
    field                       unit  source of the default
    ==========================  ====  =======================================
    word_bits                   bit   Section I, "a word length of 16 bit"
    one_pu_code                 LSB   Section I, 1 pu = 3FFFh
    one_pu_v                    V     Section I, "equivalent to 5V" at the DAC
    coefficient_fraction_bits   bit   16: the paper does not say; a 32-bit
                                      Q16.16 gain register holds Ki T = 0.00207
                                      to 0.3 %
    ==========================  ====  =======================================
    """

    word_bits: int = 16
    one_pu_code: int = 0x3FFF
    one_pu_v: float = 5.0
    coefficient_fraction_bits: int = 16

    def __post_init__(self) -> None:
        bounds = (("word_bits", 4, 32), ("one_pu_code", 1, 2 ** 31), ("coefficient_fraction_bits", 0, 32))
        for name, low, high in bounds:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"fixed_point.{name} must be an integer from {low} to {high}, got {value!r}")
        if self.one_pu_code >= 1 << (self.word_bits - 1):
            raise ValueError(f"fixed_point.one_pu_code {self.one_pu_code:#x} does not fit a signed "
                             f"{self.word_bits}-bit word (at most {(1 << (self.word_bits - 1)) - 1:#x})")
        if not (isinstance(self.one_pu_v, (int, float)) and math.isfinite(self.one_pu_v) and self.one_pu_v > 0):
            raise ValueError(f"fixed_point.one_pu_v must be a finite number > 0, got {self.one_pu_v!r}")

    @property
    def lsb_v(self) -> float:
        return self.one_pu_v / self.one_pu_code

    @property
    def max_code(self) -> int:
        return (1 << (self.word_bits - 1)) - 1

    @property
    def min_code(self) -> int:
        return -(1 << (self.word_bits - 1))


class FloatingPoint:
    """Double precision: values are volts, nothing wraps."""

    name = "float"
    max_volts = math.inf

    def from_volts(self, volts: float) -> float:
        return volts

    def to_volts(self, value: float) -> float:
        return value

    def coefficient(self, gain: float) -> float:
        return gain

    def mul(self, coefficient: float, value: float) -> float:
        return coefficient * value

    def add(self, a: float, b: float) -> float:
        return a + b

    def sub(self, a: float, b: float) -> float:
        return a - b


class FixedPoint:
    """Two's-complement words of ``fmt.word_bits``; see the module docstring."""

    name = "fixed"

    def __init__(self, fmt: FixedPointFormat = FixedPointFormat()) -> None:
        self.format = fmt
        self._half = 1 << (fmt.word_bits - 1)
        self._mask = (1 << fmt.word_bits) - 1
        self._shift = fmt.coefficient_fraction_bits
        self._lsb_v = fmt.lsb_v

    def wrap(self, value: int) -> int:
        """The word's value after an overflow: modulo 2^word_bits, in [-2^(n-1), 2^(n-1))."""
        return ((value + self._half) & self._mask) - self._half

    def from_volts(self, volts: float) -> int:
        """An input sample (an ADC's reading): rounded to the nearest code, clipped to the word."""
        code = round(volts / self._lsb_v)
        return min(max(code, -self._half), self._half - 1)

    def to_volts(self, value: int) -> float:
        return value * self._lsb_v

    def coefficient(self, gain: float) -> int:
        """``gain`` as a coefficient; ValueError if it does not fit its register (twice the word)."""
        limit = 1 << (2 * self.format.word_bits - 1)
        scaled = gain * (1 << self._shift)
        if not (math.isfinite(scaled) and -limit <= round(scaled) < limit):
            raise ValueError(f"gain {gain:g} does not fit a {2 * self.format.word_bits}-bit coefficient with "
                             f"{self._shift} fraction bits (at most {(limit - 1) / (1 << self._shift):g})")
        return round(scaled)

    @property
    def max_volts(self) -> float:
        """The largest value a word holds."""
        return self.format.max_code * self._lsb_v

    def mul(self, coefficient: int, value: int) -> int:
        return self.wrap((coefficient * value) >> self._shift)

    def add(self, a: int, b: int) -> int:
        return self.wrap(a + b)

    def sub(self, a: int, b: int) -> int:
        return self.wrap(a - b)


Arithmetic = FloatingPoint | FixedPoint
ARITHMETICS = ("float", "fixed")


def make_arithmetic(name: str, fmt: FixedPointFormat = FixedPointFormat()) -> Arithmetic:
    if name == "float":
        return FloatingPoint()
    if name == "fixed":
        return FixedPoint(fmt)
    raise ValueError(f"unknown arithmetic {name!r}; allowed: {', '.join(ARITHMETICS)}")
