"""The layer contract (docs/design.md, "Layers") holds, and the checker catches breaches."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.layers import PACKAGES, check

ROOT = Path(__file__).resolve().parents[1]


def test_the_tree_keeps_the_layer_contract():
    violations = check(ROOT)
    assert not violations, "\n".join(map(str, violations))


@pytest.fixture
def tree(tmp_path):
    """A copy of the packages, to plant violations in."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _plant(tree: Path, module: str, code: str) -> None:
    path = tree / (module.replace(".", "/") + ".py")
    path.write_text(path.read_text() + "\n" + code + "\n")


PLANTED = [
    # an upward import at the top of the floor
    ("common.costs", "from wsn_ugv.app.sim import simulate", "the floor imports only the floor"),
    # a core reaching into another core, hidden inside a function
    (
        "base_station.station",
        "def _f():\n    from sensor_node.actuator_buffer import ActuatorBuffer",
        "cores are independent of each other",
    ),
    # a core importing its own package's shell
    ("sensor_node.node", "import sensor_node.shell", "a core may not import the shell layer"),
    # a core that reads the clock
    ("netem.link", "def _g():\n    import time", "sans-IO"),
    # the I/O kit importing a core
    ("wsn_io.files", "from netem.link import Link", "the I/O kit imports only"),
    # a shell driving another package's core
    (
        "sensor_node.shell",
        "from base_station.station import BaseStation",
        "a shell drives its own package's core only",
    ),
    # a shell importing the app
    ("netem.shell.ctl", "from wsn_ugv.app import cli", "a shell may not import the app"),
    # a relative import from a core into another core
    ("netem.loss", "from ..sensor_node import plant", "cores are independent of each other"),
    # a dynamic import of the app from the floor
    (
        "common.config",
        "def _i():\n    import importlib\n    importlib.import_module('wsn_ugv.app.cli')",
        "the floor imports only the floor",
    ),
    # a cycle between two floor modules, through a function-level import
    ("common.path", "def _h():\n    from common.costs import cost_indexes", "import cycle"),
]


def test_a_module_takes_its_layer_from_its_path():
    """No hand list: a new file under ``<core>/shell/`` is a shell, any other file of a core
    package a core, ``wsn_io`` the kit, ``wsn_ugv`` the app."""
    from tests.layers import layer

    assert layer("netem.shell.newthing") == "shell" and layer("netem.shell") == "shell"
    assert layer("sensor_node.shell") == layer("base_station.__main__") == "shell"
    assert layer("netem.shellfish") == layer("base_station.station") == "core"
    assert layer("wsn_io.viz.sink") == "kit" and layer("wsn_ugv.app.demo") == "app"
    assert layer("common.wire") == "floor"


def test_a_new_shell_module_that_reads_the_clock_is_allowed_and_a_core_is_not(tree):
    (tree / "netem" / "shell" / "newshell.py").write_text("import time\nimport netem.engine\n")
    assert check(tree) == []
    (tree / "netem" / "newcore.py").write_text("import time\n")
    assert [v.rule for v in check(tree)] == ["the core is sans-IO and may not import time"]


@pytest.mark.parametrize("module,code,rule", PLANTED, ids=[p[0] for p in PLANTED])
def test_a_planted_violation_is_caught(tree, module, code, rule):
    assert check(tree) == []
    _plant(tree, module, code)
    found = check(tree)
    assert any(rule in v.rule for v in found), [str(v) for v in found]


def test_the_sensor_node_never_imports_python_control():
    """Start-up: the robot's process needs no design, so neither python-control nor
    scipy.signal (1.3 s of imports) may be loaded, even once it has built its node."""
    code = (
        "import sys\n"
        "import sensor_node.shell  # noqa: F401\n"
        "from common.config import load_config, resolve_scenario\n"
        "from common.system import build_system\n"
        "from sensor_node.node import SensorNode\n"
        "system = build_system(resolve_scenario(load_config(None), 'e'))\n"
        "SensorNode(system, seed=1)\n"
        "bad = [m for m in ('control', 'scipy.signal', 'matplotlib') if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_wsn_ugv_sensor_never_imports_python_control():
    """The whole `wsn-ugv sensor` start-up path (the CLI, the process shell, its node, its
    transport, a short run on loopback) loads neither python-control nor scipy.signal."""
    from tests.ports import free_ports

    peer = free_ports(1)[0]
    code = (
        "import sys\n"
        "from wsn_ugv.app.cli import main\n"
        f"rc = main(['sensor', '--listen', '127.0.0.1:0', '--peer', '127.0.0.1:{peer}',\n"
        "           '--duration', '0.2', '--start-delay', '0.05', '--spin-ms', '0',\n"
        "           '--insecure'])\n"
        "bad = [m for m in ('control', 'scipy.signal', 'matplotlib') if m in sys.modules]\n"
        "print(rc, bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.stdout.strip().splitlines()[-1:] == ["0 []"], out.stdout + out.stderr
    assert "sensor: ready" in out.stderr  # it did start and run
