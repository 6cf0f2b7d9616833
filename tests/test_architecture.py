"""Rules of the house (docs/architecture.md), checked by import-linter and by reading the sources."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PIPELINE_ALLOWED = {"numpy", "cv2", "onnxruntime", "scipy", "filterpy", "matplotlib", "worker"}


def test_import_contracts_hold() -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout, proc.stdout


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_pipeline_imports_only_the_allowed_libraries() -> None:
    stdlib = set(sys.stdlib_module_names)
    offenders = {}
    paths = sorted((ROOT / "worker" / "pipeline").rglob("*.py"))
    assert len(paths) > 20, "the walk must reach the stage subpackages"
    for path in paths:
        bad = {n for n in _top_level_imports(path) if n not in stdlib and n not in PIPELINE_ALLOWED}
        if bad:
            offenders[str(path.relative_to(ROOT))] = sorted(bad)
    assert not offenders, f"worker/pipeline must stay pure: {offenders}"


def test_no_print_in_library_code() -> None:
    offenders = []
    for pkg in ("app", "worker/pipeline", "web"):
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders
