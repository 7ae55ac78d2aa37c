"""The layers show: the core library never imports the outer layer."""

import ast
from pathlib import Path

import mixioc

OUTER = ("mixioc.experiments", "mixioc.cli", "mixioc.tasks")


def test_core_imports_no_outer_layer():
    core = Path(mixioc.__file__).parent / "core"
    for source in core.glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(OUTER), f"{source.name} imports {name}"
