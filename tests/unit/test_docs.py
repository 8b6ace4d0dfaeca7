"""The docs stay true: every pointer into the code names something that is there, and the
benchmarks page is what the benchmarks' JSON says."""

from __future__ import annotations

import ast
import re

from tests.harness import ROOT, python

DOCS = ROOT / "docs"
#: [`name`](../path.py): the function, class or method ``name`` defined in that file.
POINTER = re.compile(r"\[`([A-Za-z_][\w.]*)`\]\((\.\./[^)#\s]+\.py)\)")


def _defined(path) -> set[str]:
    names = set()
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


def test_every_pointer_in_the_design_names_what_is_there():
    text = (DOCS / "design.md").read_text()
    pointers = POINTER.findall(text)
    assert len(pointers) > 30  # the maths is pointed at, not only described
    missing = []
    for name, rel in pointers:
        path = (DOCS / rel).resolve()
        if not path.is_file():
            missing.append(f"{rel}: no such file")
        elif name != path.stem and name.split(".")[-1] not in _defined(path):
            missing.append(f"{name} in {rel}")
    assert missing == []


def test_the_benchmarks_page_is_what_the_results_say():
    out = python(str(ROOT / "bench" / "report.py"), "--check")
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_readme_cites_only_documents_that_exist():
    text = (ROOT / "README.md").read_text()
    for rel in re.findall(r"\]\(([^)#\s]+\.md)\)", text):
        assert (ROOT / rel).is_file(), rel
    assert "DESIGN.md" not in text
