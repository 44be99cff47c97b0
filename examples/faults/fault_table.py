"""Run one fault of each kind against a reference run and print what the bench detected and did (markdown).

    python examples/faults/fault_table.py [--out DIR] [--kinds drop,corrupt,...]

Each row: ``espina_table2_1khz`` (0.3 s, ``answer_timeout_s = 0.5``), the conditioned-integration
controller inline on python-can's virtual bus, one ``[[faults]]`` entry (below) from 0.1 s; lockstep unless
the row says realtime. ``docs/faults.md`` explains the columns; the scenario files are left in DIR.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from harness import resources
from harness.bench import run_scenario
from harness.faults.record import account_text, detection_text
from harness.kinds import load_scenario
from harness.wire.bus import BusOptions

WINDOW = "start_s = 0.1\nduration_s = 0.02\n"
#: (row name, [[faults]] body, mode)
FAULTS = [
    ("drop", 'kind = "drop"\nframes = ["Feedback"]\nprobability = 0.3\nseed = 8\n' + WINDOW, "lockstep"),
    ("drop (realtime)", 'kind = "drop"\nframes = ["Feedback"]\nprobability = 0.3\nseed = 8\n' + WINDOW, "realtime"),
    ("delay", 'kind = "delay"\nframes = ["Command"]\ndelay_s = 0.002\n' + WINDOW, "lockstep"),
    ("delay (realtime)", 'kind = "delay"\nframes = ["Command"]\ndelay_s = 0.002\n' + WINDOW, "realtime"),
    ("jitter (realtime)", 'kind = "jitter"\nframes = ["Feedback"]\njitter_s = 0.002\nseed = 2\n' + WINDOW, "realtime"),
    ("duplicate", 'kind = "duplicate"\nframes = ["Command"]\n' + WINDOW, "lockstep"),
    ("reorder", 'kind = "reorder"\nframes = ["SpeedReference", "Feedback"]\n' + WINDOW, "lockstep"),
    ("corrupt", 'kind = "corrupt"\nframes = ["Command"]\nbits = 2\nseed = 4\n' + WINDOW, "lockstep"),
    ("corrupt telemetry", 'kind = "corrupt"\nframes = ["ControllerTelemetry"]\nseed = 4\n' + WINDOW, "lockstep"),
    ("freeze_counter", 'kind = "freeze_counter"\nframes = ["Feedback"]\n' + WINDOW, "lockstep"),
    ("freeze_counter answer", 'kind = "freeze_counter"\nframes = ["Command"]\n' + WINDOW, "lockstep"),
    ("silence (realtime)", 'kind = "silence"\nnode = "controller"\n' + WINDOW, "realtime"),
    ("babble", 'kind = "babble"\nframe_id = 0x7F0\nframes_per_period = 20\n' + WINDOW, "lockstep"),
    ("babble on Command", 'kind = "babble"\nframe_id = 0x101\nseed = 5\n' + WINDOW, "lockstep"),
    ("out_of_range", 'kind = "out_of_range"\nframes = ["Command"]\nsignal = "TorqueRef"\nvalue = 50.0\n' + WINDOW,
     "lockstep"),
    ("forge answer", 'kind = "forge"\nframes = ["Feedback"]\nmessage = "Command"\nsignals = { TorqueRef = 1.6 }\n'
     + WINDOW, "lockstep"),
    ("forge reference", 'kind = "forge"\nframes = ["Feedback"]\nmessage = "SpeedReference"\n'
     'signals = { SpeedRef = 150.0 }\n' + WINDOW, "lockstep"),
    ("sensor_offset", 'kind = "sensor_offset"\nsignal = "Speed"\noffset = 5.0\nstart_s = 0.1\n', "lockstep"),
    ("sensor_noise", 'kind = "sensor_noise"\nsignal = "Speed"\nstd = 2.0\nseed = 11\nstart_s = 0.1\n', "lockstep"),
    ("sensor_quantisation", 'kind = "sensor_quantisation"\nsignal = "Speed"\nstep = 5.0\nstart_s = 0.1\n',
     "lockstep"),
    ("inertia_step", 'kind = "inertia_step"\nfactor = 3.0\nstart_s = 0.0\n', "lockstep"),
    ("load_step", 'kind = "load_step"\nload_nm = 0.5\nstart_s = 0.15\n', "lockstep"),
    ("dc_bus_dip", 'kind = "dc_bus_dip"\nfactor = 0.3\nstart_s = 0.0\n', "lockstep"),
]


def scenario_text() -> str:
    text = (resources.scenario_path("espina_table2_1khz")).read_text()
    return text.replace("duration_s = 0.3\n", "duration_s = 0.3\nanswer_timeout_s = 0.5\n", 1)


def did(result: dict) -> str:
    """What the run came to: its fault, else its overshoot (rad/s) and settling time."""
    if result["fault"]:
        return "plant fault " + result["fault"].split(":")[0] + f" at {result['fault_t_s'] * 1e3:.0f} ms"
    if not result["complete"]:
        return "incomplete: " + str(result["error"])
    overshoot = result["overshoot"]
    return f"complete; overshoot {overshoot:.2f} rad/s" if overshoot is not None else "complete"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="where the runs go (default: a temporary folder)")
    parser.add_argument("--kinds", default=None, help="comma-separated row names to run (default: all)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="fault-table-"))
    wanted = set(args.kinds.split(",")) if args.kinds else None
    print("| fault | mode | injected | the bench detected (what x count from t) | the controller's account | the run |")
    print("|---|---|---|---|---|---|")
    for name, body, mode in FAULTS:
        if wanted is not None and name not in wanted:
            continue
        folder = out / name.replace(" ", "_").replace("(", "").replace(")", "")
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "scenario.toml"
        path.write_text(scenario_text() + "\n[[faults]]\n" + body)
        report = run_scenario(load_scenario(path), ["conditioned"], folder / "o", BusOptions(), "auto", mode=mode,
                              progress=lambda _: None)
        result = report["results"]["conditioned"]
        fault = result["faults"][0]
        account = result["timing"].get("controller_account")
        print(f"| {name} | {mode} | {fault['injected']} | {detection_text(fault)} | "
              f"{account_text(account) if account else '-'} | {did(result)} |", flush=True)
    print(f"\nruns in {out}")


if __name__ == "__main__":
    main()
