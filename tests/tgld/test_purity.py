"""``tgld`` is a pure library: it imports none of the shell's packages."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

FORBIDDEN = {"server", "web_ui", "fastapi", "uvicorn", "viser", "sqlalchemy", "starlette"}
TGLD = Path(__file__).resolve().parents[2] / "tgld"


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_module_of_tgld_imports_the_shell():
    offenders = {str(p.relative_to(TGLD.parent)): sorted(_imported_roots(p) & FORBIDDEN) for p in TGLD.rglob("*.py")}
    offenders = {k: v for k, v in offenders.items() if v}
    assert offenders == {}


def test_importing_every_tgld_module_loads_none_of_the_shell():
    mods = sorted(
        ".".join(p.relative_to(TGLD.parent).with_suffix("").parts).removesuffix(".__init__") for p in TGLD.rglob("*.py")
    )
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {sorted(FORBIDDEN)!r})\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_torch_only_in_the_learned_predictor_module():
    users = [p for p in TGLD.rglob("*.py") if "torch" in _imported_roots(p)]
    assert all("predictor" in p.name for p in users), users
