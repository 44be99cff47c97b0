"""The wheel, installed in a fresh venv outside the checkout, is a whole bench.

The module's fixture builds the wheel from a copy of the checkout with pip (build isolation:
setuptools comes from pip's cache or PyPI), makes a venv in a temp dir and installs the wheel
into it with the dependency versions of the checkout's own venv (a constraints file, so the
comparison below tests the packaging and not a newer numpy; pip's cache has those wheels).
Every command then runs from a fresh temp dir with PYTHONPATH unset, so nothing can come from
the checkout. The reference for the scores is the same ``hil compare`` run by the checkout.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.wheel

#: Left out of the copy the wheel is built from: what a working checkout holds besides its files.
NOT_COPIED = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__",
                                    ".pytest_cache", ".cache", "out")
#: Top-level folders of the repository that the wheel must not install.
NOT_INSTALLED = {"tests", "benchmarks", "examples", "scripts", "docs", "dbc", "scenarios"}


def _version() -> str:
    """harness.__version__, read from the source (pyproject.toml takes the version from there)."""
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dynamic"] == ["version"]
    tree = ast.parse((ROOT / "harness" / "__init__.py").read_text())
    return next(node.value.value for node in tree.body
                if isinstance(node, ast.Assign) and node.targets[0].id == "__version__")


def _start(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.Popen:
    """Start ``command`` in a process group of its own (the bench's controllers are grandchildren)."""
    return subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _finish(process: subprocess.Popen, timeout_s: float = 600) -> subprocess.CompletedProcess:
    """Wait for ``process``; on timeout its whole group is killed."""
    try:
        stdout, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def _ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, f"{' '.join(map(str, result.args))} exited {result.returncode}:\n{result.stderr}"
    return result


def _run(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return _ok(_finish(_start(command, cwd, env)))


class Installed:
    """The wheel installed in a fresh venv; ``run`` runs a command from a fresh folder outside the checkout."""

    def __init__(self, venv: Path, wheel: Path, elsewhere: Path) -> None:
        self.venv, self.wheel, self.elsewhere = venv, wheel, elsewhere
        self.env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}

    @property
    def python(self) -> str:
        return str(self.venv / "bin" / "python")

    @property
    def hil(self) -> str:
        return str(self.venv / "bin" / "hil")

    def start(self, *command: str) -> subprocess.Popen:
        return _start(list(command), self.elsewhere, self.env)

    def run(self, *command: str) -> subprocess.CompletedProcess:
        return _ok(_finish(self.start(*command)))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    work = tmp_path_factory.mktemp("packaging")
    assert not work.is_relative_to(ROOT), "the venv must be outside the checkout"
    source, wheels, venv = work / "source", work / "wheels", work / "venv"
    shutil.copytree(ROOT, source, ignore=NOT_COPIED)  # so that the build leaves nothing in the checkout
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--quiet"]
    env = dict(os.environ)
    _run([*pip, "wheel", "--no-deps", "--wheel-dir", str(wheels), str(source)], work, env)
    (wheel,) = wheels.glob("*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], work, env)
    constraints = work / "constraints.txt"
    constraints.write_text(_run([*pip, "freeze", "--exclude-editable"], work, env).stdout)
    _run([*pip, "--python", str(venv / "bin" / "python"), "install", "--constraint", str(constraints), str(wheel)],
         work, env)
    elsewhere = work / "elsewhere"
    elsewhere.mkdir()
    return Installed(venv, wheel, elsewhere)


def test_the_wheel_is_named_after_pyproject(installed):
    assert installed.wheel.name == f"hil_bench-{_version()}-py3-none-any.whl"


def test_help_and_version(installed):
    assert "usage: hil" in installed.run(installed.hil, "--help").stdout
    assert installed.run(installed.hil, "--version").stdout.strip() == f"hil-bench {_version()}"


def test_scenarios_lists_every_bundled_file_with_its_kind_and_description(installed):
    lines = installed.run(installed.hil, "scenarios").stdout.splitlines()
    expected = []
    for path in sorted(SCENARIOS.glob("*.toml")):
        head = tomllib.loads(path.read_text())["scenario"]
        expected.append([path.stem, head.get("kind", "speed_loop"), *head.get("description", "").split()])
    assert [line.split() for line in lines] == expected
    assert len({line.index(kind) for line, (_, kind, *_) in zip(lines, expected)}) == 1, "the kinds are aligned"


def test_installed_files_are_the_packages_and_their_data_only(installed):
    listing = installed.run(installed.python, "-c", "import importlib.metadata as m, json; "
                            "print(json.dumps([str(f) for f in m.files('hil-bench')]))").stdout
    files = set(json.loads(listing))
    tops = {Path(f).parts[0] for f in files}
    assert not tops & NOT_INSTALLED, sorted(tops)
    assert tops <= {"harness", "plant", f"hil_bench-{_version()}.dist-info", ".."}, sorted(tops)  # ..: bin/hil
    assert "harness/dbc/hil_bench.dbc" in files
    assert "harness/scenarios/README.md" in files
    assert {f"harness/scenarios/{p.name}" for p in SCENARIOS.glob("*.toml")} <= files
    assert {f"plant/presets/{p.name}" for p in (ROOT / "plant" / "presets").glob("*.toml")} <= files
    assert {f"harness/current_control/{p.name}" for p in (ROOT / "harness" / "current_control").glob("*.py")} <= files


def test_importing_the_loop_does_not_import_rerun_nor_the_checkout(installed):
    where = installed.run(installed.python, "-c", "import sys, harness.bench, harness.cli, plant; "
                          "assert 'rerun' not in sys.modules, 'rerun imported'; "
                          "print(harness.__file__); print(plant.__file__)").stdout.split()
    assert all(Path(path).is_relative_to(installed.venv) for path in where), where


def test_compare_from_elsewhere_scores_as_the_checkout(installed, tmp_path):
    # the checkout's own run is the reference; both run at once (lockstep is deterministic)
    mine = installed.start(installed.hil, "compare", "espina_table2_no_load", "--out", str(tmp_path / "installed"),
                           "--no-rrd")
    reference = _start([sys.executable, "-m", "harness.cli", "compare", "espina_table2_no_load",
                        "--out", str(tmp_path / "checkout"), "--no-rrd"], ROOT,
                       {**os.environ, "PYTHONPATH": str(ROOT)})
    results = [_finish(mine), _finish(reference)]  # both, before either can fail the test
    for result in results:
        _ok(result)
    installed_report = json.loads((tmp_path / "installed" / "report.json").read_text())
    checkout_report = json.loads((tmp_path / "checkout" / "report.json").read_text())
    # the installed bench read its own copy of the scenario, with the checkout's bytes
    assert Path(installed_report["scenario"]["path"]).is_relative_to(installed.venv)
    assert installed_report["scenario"]["sha256"] == checkout_report["scenario"]["sha256"]
    assert installed_report["complete"] and checkout_report["complete"]

    def scores(report: dict) -> dict:
        return {strategy: {k: v for k, v in result.items() if k != "timing"}  # timing: the wall clock's
                for strategy, result in report["results"].items()}

    assert list(installed_report["results"]) == list(checkout_report["results"])
    assert scores(installed_report) == scores(checkout_report)  # to the last digit
