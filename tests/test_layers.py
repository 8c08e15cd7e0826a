"""Layers that point one way: the simulator imports nothing of the ground station's.

holofc.ground (the demo, its reports and figures, the operator's tools) flies the
simulator; the simulator must not reach back up (issue 25, item 2). What both need (the
verdicts a flight must meet) lives below both, in holofc.verdicts.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SIM = Path(__file__).resolve().parents[1] / "holofc" / "sim"
FORBIDDEN = "holofc.ground"


def _forbidden_imports(source: str, filename: str = "<src>") -> list[tuple[int, str]]:
    """(line, module) of every import of holofc.ground in source, wherever it stands
    (module level, inside functions, classes or if-blocks: ast.walk visits them all)."""
    out = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:        # relative: sim's modules use none; resolve if one appears
                base = ".".join(Path(filename).with_suffix("").parts[-node.level - 1:-1])
                names = [f"holofc.sim.{base}.{node.module or ''}"]
            else:
                mod = node.module or ""
                names = [mod] + ([f"{mod}.{a.name}" for a in node.names] if mod == "holofc"
                                 else [])
        else:
            continue
        out += [(node.lineno, n) for n in names
                if n == FORBIDDEN or n.startswith(FORBIDDEN + ".")]
    return out


def test_the_checker_sees_function_local_and_from_imports():
    src = ("import os\n"
           "def f():\n"
           "    from holofc.ground.demo import X\n"
           "class C:\n"
           "    def g(self):\n"
           "        import holofc.ground.plot as p\n"
           "from holofc import ground\n"
           "from holofc import params\n"
           "import holofc.groundwork\n")
    assert sorted(_forbidden_imports(src)) == [(3, "holofc.ground.demo"),
                                               (6, "holofc.ground.plot"),
                                               (7, "holofc.ground")]


def test_no_module_of_sim_imports_ground():
    files = sorted(SIM.rglob("*.py"))
    assert len(files) > 15, files          # the walk found the package
    bad = {str(f.relative_to(SIM)): hits for f in files
           if (hits := _forbidden_imports(f.read_text(), str(f)))}
    assert not bad, f"holofc.sim imports holofc.ground: {bad}"


def test_importing_lockstep_loads_no_ground_module():
    code = ("import sys, holofc.sim.lockstep, holofc.sim.campaign.campaign, "
            "holofc.sim.plant.closed_loop, holofc.sim.world.emulate\n"
            "print(sorted(m for m in sys.modules if m.startswith('holofc.ground')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
