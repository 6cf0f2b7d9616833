"""Rules of the house (docs/architecture.md), checked by import-linter and by reading the sources."""

from __future__ import annotations

import ast
import re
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


# The repository stands alone: the rationale the code cites lives in docs/ (physics.md, reliability.md,
# architecture.md), never in notes outside the repository.
# Case matters for the file names (docs/physics.md is ours, PHYSICS.md is not); "RELIABILITY Q7" style
# scenario citations count too.
OUTSIDE_DOCUMENTS = re.compile(r"\b(PHYSICS|CONVENTIONS|RELIABILITY)\.md\b|\bRELIABILITY [A-Z][0-9]|(?i:house rules?\b)")
CITING_SUFFIXES = {".py", ".md", ".js", ".html", ".toml"}


def test_no_file_cites_a_document_outside_the_repository() -> None:
    this_file = Path(__file__).resolve()
    offenders = []
    paths = [p for d in ("app", "worker", "web", "tests", "bench", "docs", "migrations")
             for p in sorted((ROOT / d).rglob("*"))]
    assert len(paths) > 100, "the walk must reach the sources"
    for path in paths:
        if path.suffix not in CITING_SUFFIXES or not path.is_file() or path.resolve() == this_file:
            continue
        if any(part in {".venv", "node_modules", "__pycache__", ".cache"} for part in path.parts):
            continue
        for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE_DOCUMENTS.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not offenders, "cite docs/ instead:\n" + "\n".join(offenders)


#: The engine's modules stay small enough to read (docs/architecture.md): one concern each.
MAX_ENGINE_MODULE_LINES = 800


def test_no_engine_module_is_over_800_lines() -> None:
    paths = sorted((ROOT / "worker" / "pipeline").rglob("*.py"))
    long = {str(p.relative_to(ROOT)): n for p in paths if (n := len(p.read_text().splitlines())) > MAX_ENGINE_MODULE_LINES}
    assert not long, f"split these modules by concern: {long}"


def test_every_engine_stage_names_its_entry_points() -> None:
    stages = [p for p in (ROOT / "worker" / "pipeline").iterdir() if p.is_dir() and p.name != "__pycache__"]
    assert len(stages) >= 8
    for stage in stages:
        init = stage / "__init__.py"
        assert init.is_file(), f"{stage.name} is not a package"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc, f"worker/pipeline/{stage.name}/__init__.py has no docstring naming its entry points"
