"""The log package's shape (issue 9): it depends on nothing of the simulator, and its pure modules (the
decoders, the record and chunk checks, the walk, the damage bookkeeping) and tellonav/h264.py do no I/O."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

LOG = REPO / "tellonav" / "log"
PURE = ["decode.py", "records.py", "scan.py", "damage.py", "summary.py", "topics.py"]
# Files, sockets, threads, processes and clocks live at the edges (writer, reader, recovery, cli). (mmap
# names the type of a mapped log's bytes in records.py; the reader is what maps a file.)
EDGE_MODULES = {
    "os",
    "socket",
    "threading",
    "time",
    "datetime",
    "tempfile",
    "pathlib",
    "subprocess",
    "signal",
    "shutil",
    "select",
}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", sorted(LOG.glob("*.py")), ids=lambda p: p.name)
def test_no_log_module_imports_the_simulator(path: Path) -> None:
    assert not {m for m in _imports(path) if m == "tellonav.sim" or m.startswith("tellonav.sim.")}


@pytest.mark.parametrize("path", [LOG / name for name in PURE] + [REPO / "tellonav" / "h264.py"], ids=lambda p: p.name)
def test_pure_modules_import_no_io(path: Path) -> None:
    assert not {m for m in _imports(path) if m.split(".")[0] in EDGE_MODULES}


def test_the_log_commands_load_no_simulator_module() -> None:
    code = (
        "import sys, tellonav.log, tellonav.log.cli, tellonav.log.recovery; "
        "print(sorted(m for m in sys.modules if m.startswith('tellonav.sim')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == "[]"
