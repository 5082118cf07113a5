"""Architecture contracts of DESIGN.md section 1, enforced: import-linter's contracts in
pyproject.toml (intent imports neither sim nor envs; sim imports only intent.taxonomy of intent;
envs above sim), and no package imports a script module."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe, "import-linter is not installed (it is in the [test] extra)"
    proc = subprocess.run([exe, "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "3 kept, 0 broken" in proc.stdout


def test_packages_never_import_scripts():
    scripts = {p.stem for p in (ROOT / "scripts").glob("*.py")}
    bad = []
    for pkg in ("sim", "intent", "envs"):
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name.split(".")[0] for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module.split(".")[0]]
                bad += [f"{path.relative_to(ROOT)}:{node.lineno} imports {n}" for n in names if n in scripts or n == "scripts"]
    assert not bad, "\n".join(bad)
