"""Any scenario text is either a loaded scenario or one line naming the file, never another exception.

The texts are built from the bundled scenarios of every kind (a speed loop, an open loop, a closed
phase-current loop) and from junk:

* a sweep: each real key of the kind set, in turn, to each of ``JUNK_VALUES`` (a list, a table, NaN,
  inf, huge, tiny and negative numbers, a string, a boolean): 15 values x (48 + 2 x 44) keys, 2,040 loads;
* hypothesis, ``MUTATED_EXAMPLES``: their tables with one to three mutations (a real key set to junk, to
  a number or deleted, a table deleted or made junk, an unknown key added), junk nested up to 12 leaves;
* hypothesis, ``TEXT_EXAMPLES``: their text with a value replaced by a junk literal (nan, 1e309, a date,
  300-deep brackets, an open string, ...) or bytes spliced in (not UTF-8 as often as not);
* hypothesis, ``JUNK_EXAMPLES``: arbitrary bytes, and arrays, inline tables and dotted headers nested
  1 to 3000 deep.

Each is loaded in this process (:func:`harness.kinds.load_scenario`): a scenario, or an
``InputError`` (``ScenarioError`` is one) whose message is one line starting with the file's path.
``CLI_EXAMPLES`` (each is a process, and maybe a run) go through ``hil run FILE --strategy S``, from
bases cut to 0.05 s: exit 2 with the very line the load gave, or a run whose report is complete.
The hypothesis examples are derandomized (the same every run, no example database): 300 + 200 + 100 in
process and 9 through the CLI (3 a kind; ``--hypothesis-show-statistics`` shows their exit statuses).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import fields

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from harness.errors import InputError
from harness.kinds import load_scenario
from harness.kinds.phase_current.scenario import FIXED_POINT_KEYS
from harness.kinds.phase_current.scenario import SCHEMA as PHASE_SCHEMA
from harness.kinds.speed_loop.scenario import PLANT_SECTIONS
from harness.kinds.speed_loop.scenario import SCHEMA as SPEED_SCHEMA
from harness.schema import ScenarioHead
from plant.params import DriveParameters
from plant.rl_load import RlLoadParameters

from conftest import SCENARIOS, run_hil

MUTATED_EXAMPLES, TEXT_EXAMPLES, JUNK_EXAMPLES, CLI_EXAMPLES = 300, 200, 100, 9
#: One bundled scenario of each kind, and the strategy a run of it takes.
BASES = {"espina_table2_1khz": "conditioned", "ghoshal_fig2_pi_rollover": "pi_fixed",
         "ghoshal_fig13_current_tracking": "pr_method2_fixed"}
BASE_TABLES = {name: tomllib.loads((SCENARIOS / f"{name}.toml").read_text()) for name in BASES}
#: Every real key of each base's kind, as a path of table names and the key (the plant's and the fixed
#: point's sub-tables too).
SPEED_PATHS = sorted({(table, key) for table, keys in SPEED_SCHEMA.items() for key in keys}
                     | {("plant", section, f.name) for section in PLANT_SECTIONS
                        for f in fields(getattr(DriveParameters(), section))})
PHASE_PATHS = sorted({(table, key) for table, keys in PHASE_SCHEMA.items() for key in keys}
                     | {("plant", "rl_load", f.name) for f in fields(RlLoadParameters)}
                     | {("controller", "fixed_point", key) for key in FIXED_POINT_KEYS})
REAL_PATHS = {"espina_table2_1khz": SPEED_PATHS, "ghoshal_fig2_pi_rollover": PHASE_PATHS,
              "ghoshal_fig13_current_tracking": PHASE_PATHS}
LOAD_SETTINGS = dict(deadline=None, derandomize=True, database=None,
                     suppress_health_check=[HealthCheck.too_slow])


def toml_string(text: str) -> str:
    """A TOML basic string: JSON's escapes are TOML's, but for DEL and what lies beyond the BMP (kept as is)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(value) -> str:
    """``value`` as a TOML literal (tables inline); NaN and inf as TOML spells them."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{ " + ", ".join(f"{toml_string(str(k))} = {toml_value(v)}" for k, v in value.items()) + " }"


def toml_document(tables: dict) -> str:
    """A document: top-level values first, then one ``[table]`` each."""
    lines = [f"{toml_string(str(k))} = {toml_value(v)}" for k, v in tables.items() if not isinstance(v, dict)]
    for name, table in tables.items():
        if isinstance(table, dict):
            lines.append(f"[{toml_string(str(name))}]")
            lines += [f"{toml_string(str(k))} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e-300, 5e-324, 1e300, 1.7976931348623157e308, 2**63 - 1, -(2**63)]),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
)
plausible = st.floats(min_value=-1e4, max_value=1e4)  # often within a key's range, so the load goes further
scalars = st.one_of(numbers, st.booleans(), st.text(max_size=12))
junk = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                    max_leaves=12)


#: What a mutation does, as often as it is listed.
ACTIONS = ["set"] * 6 + ["delete_key", "delete_table", "unknown", "not_a_table"]


@st.composite
def mutated_tables(draw, base: str | None = None, tables: dict | None = None, fewest: int = 1) -> dict:
    """A bundled scenario's tables (``base``'s, or ``tables`` of that kind) with ``fewest`` to three
    mutations: one of its kind's keys set to junk, to a number or deleted, a table deleted or made junk,
    or an unknown key added."""
    base = base or draw(st.sampled_from(sorted(BASES)))
    tables = json.loads(json.dumps(tables or BASE_TABLES[base]))
    for _ in range(draw(st.integers(fewest, 3))):
        *path, key = draw(st.sampled_from(REAL_PATHS[base]))
        action = draw(st.sampled_from(ACTIONS))
        table = tables
        for name in path:  # the key's table, made if missing (unless something else is in its place)
            table = table.setdefault(name, {}) if isinstance(table, dict) else None
        if not isinstance(table, dict):
            continue
        if action == "set":
            table[key] = draw(st.one_of(junk, numbers, plausible))
        elif action == "delete_key":
            table.pop(key, None)
        elif action == "delete_table":
            tables.pop(path[0], None)
        elif action == "unknown":
            table[draw(st.text(min_size=1, max_size=8))] = draw(junk)
        else:
            tables[path[0]] = draw(junk)
    return tables


JUNK_LITERALS = ["nan", "-nan", "inf", "-inf", "1e309", "0", "-1", "1e-300", "5e-324", '"x"', "[]", "{}", "true",
                 "99999999999999999999", "0x7fffffffffffffff", "1979-05-27", "[" * 300 + "]" * 300, "{ a = { b = 1 } }",
                 '"""', "'", ""]


@st.composite
def mutated_text(draw) -> bytes:
    """A bundled file's bytes with one value replaced by a junk literal, or random bytes spliced in."""
    text = (SCENARIOS / f"{draw(st.sampled_from(sorted(BASES)))}.toml").read_bytes()
    lines = text.split(b"\n")
    i = draw(st.integers(0, len(lines) - 1))
    if draw(st.booleans()) and b" = " in lines[i]:
        key = lines[i].split(b" = ", 1)[0]
        lines[i] = key + b" = " + draw(st.sampled_from(JUNK_LITERALS)).encode()
    else:
        lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))] + draw(st.binary(max_size=8))
    return b"\n".join(lines)


junk_bytes = st.one_of(
    st.binary(max_size=200),
    st.integers(1, 3000).map(lambda n: ("a = " + "[" * n + "]" * n + "\n").encode()),
    st.integers(1, 3000).map(lambda n: ("a = " + "{b = " * n + "1" + "}" * n + "\n").encode()),
    st.integers(1, 500).map(lambda n: ("[" + ".".join(["t"] * n) + "]\n").encode()),
)


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    return tmp_path_factory.mktemp("properties") / "scenario.toml"


def loaded_or_one_line(path) -> ScenarioHead | str:
    """The scenario, or the one line its InputError says (naming the file); any other exception fails the test."""
    try:
        scenario = load_scenario(path)
    except InputError as err:
        message = str(err)
        assert "\n" not in message and message.startswith(f"{path}: "), message
        return message
    assert isinstance(scenario, ScenarioHead)
    return scenario


@settings(max_examples=MUTATED_EXAMPLES, **LOAD_SETTINGS)
@given(tables=mutated_tables())
def test_mutated_scenarios_load_or_fail_in_one_line(scenario_file, tables):
    scenario_file.write_text(toml_document(tables))
    loaded_or_one_line(scenario_file)


@settings(max_examples=TEXT_EXAMPLES, **LOAD_SETTINGS)
@given(data=mutated_text())
def test_mutated_scenario_text_loads_or_fails_in_one_line(scenario_file, data):
    scenario_file.write_bytes(data)
    loaded_or_one_line(scenario_file)


@settings(max_examples=JUNK_EXAMPLES, **LOAD_SETTINGS)
@given(data=junk_bytes)
def test_junk_loads_or_fails_in_one_line(scenario_file, data):
    scenario_file.write_bytes(data)
    loaded_or_one_line(scenario_file)


#: A value of each kind of junk, for every key in turn.
JUNK_VALUES = [[], [1, "x"], {}, {"a": {"b": 1}}, math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0, -1,
               2**63 - 1, "x", True]


@pytest.mark.parametrize("base", sorted(BASES))
def test_every_key_with_every_kind_of_junk_loads_or_fails_in_one_line(scenario_file, base):
    """The sweep behind the random search: each real key of the kind set to each value of JUNK_VALUES."""
    for *path, key in REAL_PATHS[base]:
        for value in JUNK_VALUES:
            tables = json.loads(json.dumps(BASE_TABLES[base]))
            table = tables
            for name in path:
                table = table.setdefault(name, {})
            table[key] = value
            scenario_file.write_text(toml_document(tables))
            loaded_or_one_line(scenario_file)


def test_a_key_with_line_breaks_is_named_in_one_line(scenario_file):
    """Hypothesis found it: TOML's quoted keys may hold a line break, which the message named as it was."""
    for base, tables in BASE_TABLES.items():
        for name in tables:
            changed = json.loads(json.dumps(tables))
            changed[name]["a\nb\u2028c"] = 1
            scenario_file.write_text(toml_document(changed))
            assert "[" + name + "] a\\nb\\u2028c: unknown key" in loaded_or_one_line(scenario_file)


def test_the_documents_are_what_tomllib_reads():
    """The serializer above is an independent writer: tomllib reads back the tables it wrote."""
    for tables in BASE_TABLES.values():
        assert tomllib.loads(toml_document(tables)) == tables
    assert {("scenario", "duration_s"), ("plant", "integration", "max_substep_s")} <= set(SPEED_PATHS)
    assert {("stimulus", "waveform"), ("controller", "fixed_point", "word_bits")} <= set(PHASE_PATHS)


@pytest.mark.parametrize("base", sorted(BASES))
@settings(max_examples=CLI_EXAMPLES // len(BASES), **LOAD_SETTINGS)
@given(data=st.data())
def test_through_the_cli_one_line_and_exit_2_or_a_run(tmp_path_factory, base, data):
    """``hil run FILE --strategy S``: the load's one line and exit 2, or a run whose report is complete.
    The bases are cut to 0.05 s (at most 500 periods) before they are mutated (none to three times), so
    that a valid run is short."""
    short = json.loads(json.dumps(BASE_TABLES[base]))
    short["scenario"]["duration_s"] = 0.05
    tables = data.draw(mutated_tables(base, short, fewest=0))
    folder = tmp_path_factory.mktemp("cli")
    path = folder / "scenario.toml"
    path.write_text(toml_document(tables))
    outcome = loaded_or_one_line(path)
    assume(isinstance(outcome, str) or outcome.periods <= 2000)  # a valid run, but short
    result = run_hil("run", str(path), "--strategy", BASES[base], "--no-rrd", "--out", str(folder / "out"))
    assert "Traceback" not in result.stderr
    event(f"exit {result.returncode}")  # pytest --hypothesis-show-statistics
    if isinstance(outcome, str):
        assert result.returncode == 2 and result.stderr.strip().splitlines() == [f"hil: error: {outcome}"]
    else:
        assert result.returncode in (0, 2, 4), result.stderr
        if result.returncode == 2:  # refused after the load (a strategy of another kind): still one line
            assert len(result.stderr.strip().splitlines()) == 1 and result.stderr.startswith("hil: error: ")
        else:
            assert json.loads((folder / "out" / "report.json").read_text())["complete"] is True
