"""Our speed loop on the bench: Espina et al. Table II's step (0 -> 100 rad/s at no load), cut to 0.1 s
(past settling at about 57 ms), on whatever bus the command line (or python-can's configuration) gives.

* our back-calculation PI (examples/laws/back_calculation.py) run by the bench, held to our criteria and
  to the paper's values for the strategy it implements (tracking, Table II);
* our C firmware (examples/firmware) on a real bus as the external controller, held to the same criteria.

    pytest examples/pytest -c examples/pytest/pytest.ini                  # virtual bus: the firmware skips
    pytest examples/pytest -c examples/pytest/pytest.ini --hil-interface socketcan --hil-channel vcan0
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from harness.api import Band, load_scenario
from harness.pytest_plugin import assert_step, paper_values

from examples.laws.back_calculation import from_scenario

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"

#: Our acceptance criteria for Table II's step, whoever controls: checked by the bench after each run
#: (report.json's criteria, result.passed), as a scenario file's [criteria] table would be.
CRITERIA = {
    "rise_time_s": {"max": 0.052},              # 0 -> 100 rad/s within 52 ms (torque-limited: ~50 ms)
    "overshoot_pct": {"max": 2.0},
    "settling_time_s": {"max": 0.060},          # into +-0.5 % for good within 60 ms
    "steady_state_error": {"target": 0.0, "tolerance": 0.05},   # rad/s, at the run's end
}
TABLE_II = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.1, "criteria": CRITERIA})


def test_back_calculation_meets_our_criteria_and_table_ii(hil_bench):
    """With K_b = 1/T_t (its default) our law is the paper's tracking strategy (eq (13)), so it is held to
    Table II's tracking row. Tolerances: t_r, t_p and t_s within 2 % (the bench reproduces them within 1.5 %:
    50.7/50.3, 53.2/52.5, 57.2/56.6 ms; one control period, 0.1 ms, is 0.2 %); M_p within 0.5 rad/s of the
    paper's 1.2 rad/s (0.5 % of the step: the bench measures 1.26 with the scenario's T_t, 1.789 ms, fitted
    to Tables II and III; a relative tolerance on so small a number would mean nothing)."""
    result = hil_bench.run(TABLE_II, from_scenario(TABLE_II))
    assert result.complete, result.error
    assert result.passed, "\n".join(result.failed_criteria)
    paper = paper_values(TABLE_II, "tracking")
    assert_step(result, paper=paper,
                paper_tolerance_pct={"rise_time_s": 2.0, "peak_time_s": 2.0, "settling_time_s": 2.0},
                overshoot=Band.around(paper["overshoot"], tolerance=0.5))


@pytest.fixture
def firmware():
    """Our firmware, built (make; up to date: a no-op), its binary's path."""
    build = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR)], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout + build.stderr
    return FIRMWARE_DIR / "build" / "hil_speed_controller"


@pytest.mark.hil_real_bus
def test_c_firmware_meets_our_criteria_on_the_bus(hil_bench, firmware, tmp_path):
    """The firmware (tracking anti-windup, the scenario's gains) answers on the bus; the bench runs the
    plant against it (controller="external"). It leaves by itself after the bench's STOP; else stopped."""
    bus = hil_bench.bus.resolved()
    if bus.interface != "socketcan":
        pytest.skip(f"our firmware speaks SocketCAN only; the bus is {bus.interface}")
    settings = TABLE_II.controller
    command = [str(firmware), "--interface", str(bus.channel), "--strategy", "tracking",
               "--kp", repr(settings.gains.kp_nm_s_per_rad), "--ki", repr(settings.gains.ki_nm_per_rad),
               "--torque-limit", repr(settings.torque_limit_nm), "--period-us", str(TABLE_II.control_period_us),
               "--tracking-time-constant", repr(settings.tracking_time_constant_s), "--exit-on-stop"]
    log_path = tmp_path / "firmware.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        result = hil_bench.replace(controller="external").run(TABLE_II)
    finally:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=10)
    assert result.complete, f"{result.error}\n{log_path.read_text()}"
    assert process.returncode == 0, log_path.read_text()
    assert result.passed, "\n".join(result.failed_criteria)
    assert_step(result, paper=paper_values(TABLE_II, "tracking"),
                paper_tolerance_pct={"rise_time_s": 2.0, "peak_time_s": 2.0, "settling_time_s": 2.0})
