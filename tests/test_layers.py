"""The layers show: core never imports tasks, experiments or the CLI; tasks never import
experiments or the CLI; experiments never import the CLI. Every spelling of an import counts:
`import mixioc.tasks`, `from mixioc.tasks import x`, `from mixioc import tasks` and relative
imports."""

import ast
from pathlib import Path

import pytest

import mixioc

PACKAGE = Path(mixioc.__file__).parent
LAYERS = {"core": ("tasks", "experiments", "cli"), "tasks": ("experiments", "cli"),
          "experiments": ("cli",)}


def imported_modules(text: str, package: str) -> list[str]:
    """Every module the source `text` of a module in `package` imports, as absolute dotted
    names (names imported from a package count as its submodules, since `from mixioc import
    tasks` imports one)."""
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            found += [base] + [f"{base}.{alias.name}" for alias in node.names]
    return found


def forbidden(name: str, outer: tuple[str, ...]) -> bool:
    return any(name == f"mixioc.{layer}" or name.startswith(f"mixioc.{layer}.")
               for layer in outer)


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_inner_layers_never_import_outer_ones(layer):
    sources = sorted((PACKAGE / layer).rglob("*.py"))
    assert sources
    for source in sources:
        package = ".".join(("mixioc", *source.relative_to(PACKAGE).parent.parts))
        for name in imported_modules(source.read_text(), package):
            assert not forbidden(name, LAYERS[layer]), f"{source.name} imports {name}"


def test_the_check_sees_every_spelling():
    for text in ["from mixioc import experiments", "import mixioc.cli",
                 "from mixioc.tasks.pendulum import step", "from .. import tasks",
                 "from ..experiments import engine", "from .. import cli"]:
        names = imported_modules(text, "mixioc.core")
        assert any(forbidden(n, LAYERS["core"]) for n in names), (text, names)
    allowed = imported_modules("from mixioc.core import fit\nfrom . import losses\n"
                               "from .methods import bc", "mixioc.core")
    assert not any(forbidden(n, LAYERS["core"]) for n in allowed), allowed


def test_the_task_modules_import_each_other_without_a_circle():
    """`mixioc.tasks`' modules, as a graph of who imports whom (every spelling, lazily inside
    functions too), has no cycle: the registry lists the tasks, the MuJoCo module fills
    GymTask's hook for the simulator's G."""
    graph = {}
    for source in sorted((PACKAGE / "tasks").glob("*.py")):
        if source.stem == "__init__":
            continue
        names = imported_modules(source.read_text(), "mixioc.tasks")
        graph[source.stem] = {n.split(".")[2] for n in names
                              if n.startswith("mixioc.tasks.") and n.split(".")[2] != source.stem}
    done, active = set(), []

    def visit(node):
        assert node not in active, f"import circle: {' -> '.join([*active, node])}"
        if node in done:
            return
        active.append(node)
        for nxt in sorted(graph.get(node, ())):
            visit(nxt)
        active.pop()
        done.add(node)

    for node in sorted(graph):
        visit(node)


def test_running_episodes_does_not_import_the_fitting_code():
    """The tasks' rollouts (gym, the pendulum) call many fits' policies as one through
    `mixioc.core.chain`, never through the fitting modules."""
    fitting = ("mixioc.core.fit", "mixioc.core.batched")
    for name in ("gym", "pendulum", "chain"):
        source = PACKAGE / ("core" if name == "chain" else "tasks") / f"{name}.py"
        package = "mixioc.core" if name == "chain" else "mixioc.tasks"
        imported = imported_modules(source.read_text(), package)
        assert not [n for n in imported if n in fitting], (name, imported)
