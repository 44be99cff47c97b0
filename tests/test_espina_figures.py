"""The scenarios of Espina et al.'s Figs. 5, 8, 14-17 hold what the paper's text says of them (the paper
prints no number for these figures): the ideal loop saturates nothing, the load removal of Figs. 14-15 is
linear and the same under every strategy, a load equal to the torque limit is never rejected."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.api import Bench, load_scenario

PERIOD_S = 1e-4


def test_the_ideal_loop_reaches_no_limit_and_is_eq8s_second_order(tmp_path):
    """Figs. 5 and 8's ideal response: nothing saturates, and it is eq (8)'s second order (zeta 0.626,
    w_n 392 rad/s: M_p 8.0 rad/s), to the sampled loop's delay and its current loop (within 0.5 rad/s)."""
    result = Bench(tmp_path, rrd=False, page=False).run(
        load_scenario("espina_fig8_ideal", {"scenario.duration_s": 0.1}), "none")
    assert result.complete and result.fault is None
    assert result.scores.torque_limited_time_s == 0 and result.scores.voltage_limited_time_s == 0
    assert result.scores.saturated_time_s == 0
    zeta = (0.393 + 5e-5) / (2 * math.sqrt(0.8e-3 * 123.0))
    overshoot = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert result.scores.overshoot == pytest.approx(overshoot, abs=0.5)
    assert float(np.max(np.abs(result.trace.iq_a))) < 1000.0 / 10  # far from the over-current trip


@pytest.fixture(scope="module")
def removal(tmp_path_factory):
    """Fig. 14 up to just before the reversal: the step to 314.16 rad/s at full load, the load removed at
    0.3 s; three strategies."""
    scenario = load_scenario("espina_fig14_speed_reversal", {
        "scenario.duration_s": 0.35, "reference.steps": [{"time_s": 0.0, "speed_rad_s": 314.16}]})
    return Bench(tmp_path_factory.mktemp("fig15"), rrd=False, page=False).compare(
        scenario, ["clamp", "conditioned", "tracking"])


def test_the_load_removal_is_linear_and_equal_under_every_strategy(removal):
    """Fig. 15: no strategy saturates after the removal, so each is the same linear PI and their responses
    differ only by the states they meet it in: a linear loop's response from a state off the steady one by d
    stays within about d (zeta 0.63, 8 % overshoot), doubled for the integrator's own offset; so the
    excursions agree within 2 x the largest abs(speed - reference) at 300 ms."""
    events, offsets = {}, []
    for name in removal.results:
        trace = removal[name].trace
        window = (trace.t_s >= 0.3) & (trace.t_s < 0.35)
        assert np.all(trace.saturated[window] == 0), name
        assert np.all(trace.torque_limited[window] == 0), name
        offsets.append(abs(trace.speed_rad_s[round(0.3 / PERIOD_S)] - 314.16))
        events[name] = removal.data["results"][name]["events"][1]
        assert events[name]["kind"] == "load" and events[name]["dip_speed_rad_s"] > 314.16  # the load removed
    dips = [event["dip_rad_s"] for event in events.values()]
    assert max(dips) - min(dips) <= 2 * max(offsets)
    assert max(offsets) < 0.01 * min(dips)  # "equal": to within 1 % of the excursion
    recoveries = [event["recovery_time_s"] for event in events.values()]
    assert max(recoveries) - min(recoveries) <= PERIOD_S


def test_the_speed_at_nominal_stays_under_the_trip_and_the_rise_reaches_the_voltage_limit(removal):
    """At 314 rad/s the back-EMF (58 V) and the full iq's drops pass the 84.9 V dq limit: with iq at its
    5.8 A, (R iq + lambda P w)^2 + (P w Lq iq)^2 = 84.9^2 at w = 274 rad/s, above which the rise is
    voltage-limited (besides the first 50 us of the torque step, docs/decisions.md); the anti-windup
    strategies stay under the 377 rad/s overspeed trip."""
    for name, result in removal.results.items():
        assert result.fault is None, name
        assert float(np.max(result.trace.speed_rad_s)) < 377.0
        assert 0.02 < result.scores.voltage_limited_time_s < 0.08, name
        limited = (result.trace.voltage_limited_s > 0) & (result.trace.t_s > 1e-3)
        assert float(np.min(result.trace.speed_rad_s[limited])) == pytest.approx(274.0, abs=1.0)


def test_a_load_at_the_torque_limit_is_never_rejected_and_one_below_it_is(tmp_path):
    """Fig. 17: 1.6 N.m against the preset's 1.6 N.m limit never recovers (the drive cannot apply more than
    the load); against the scenario's 1.64 N.m it recovers into 0.5 rad/s within 0.1 s (0.04 N.m of margin
    wins 2.9 rad/s back in J x 2.9 / 0.04 = 58 ms)."""
    bench = Bench(tmp_path, rrd=False, page=False)
    stuck = bench.compare("espina_fig17_load_impact", ["conditioned"], overrides={
        "scenario.duration_s": 0.3, "plant.limits.torque_limit_nm": 1.6, "controller.torque_limit_nm": 1.6})
    event = stuck.data["results"]["conditioned"]["events"][1]
    assert event["recovery_time_s"] is None and event["dip_rad_s"] > 3.0
    assert stuck["conditioned"].trace.speed_rad_s[-1] < 97.0
    recovered = bench.compare("espina_fig17_load_impact", ["conditioned"], overrides={"scenario.duration_s": 0.3})
    event = recovered.data["results"]["conditioned"]["events"][1]
    assert 0.03 < event["recovery_time_s"] < 0.1
