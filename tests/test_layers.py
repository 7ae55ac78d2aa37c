"""The layers show: core never imports tasks, experiments or the CLI; tasks never import
experiments or the CLI; experiments never import the CLI. Every spelling of an import counts:
`import mixioc.tasks`, `from mixioc.tasks import x`, `from mixioc import tasks` and relative
imports, at a module's top or inside a function.

Inside the layers (issue 31's measures): no import circle anywhere in `mixioc/`; no task
module's imports reach the fitting code, however indirectly; `cli/fit.py`'s imports never
reach the sweep engine; and a module over `LONG` lines says in its docstring which one concept
it holds. These read the modules' own import statements. A running process also executes
every package `__init__` on the way (`mixioc/__init__.py` loads the public API, `mixioc.fit`
among it; `mixioc/cli/__init__.py` loads every sub-command to build the parser), which these
checks leave out, as they are not a dependency of the module's code."""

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
            base = from_base(node, package)
            found += [base] + [f"{base}.{alias.name}" for alias in node.names]
    return found


def from_base(node: ast.ImportFrom, package: str) -> str:
    """The absolute module a `from ... import` in `package` imports from."""
    base = node.module or ""
    if node.level:
        parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
        base = f"{parent}.{base}" if base else parent
    return base


def module_graph() -> dict[str, set[str]]:
    """Every module of `mixioc/` (packages by their `__init__`) -> the modules it imports.
    `from P import name` is an edge to `P.name` where that is a module, else to P, so that a
    package's submodules importing their siblings through it are not read as importing it."""
    files = {}
    for source in PACKAGE.rglob("*.py"):
        parts = ("mixioc", *source.relative_to(PACKAGE).with_suffix("").parts)
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = source
    graph = {}
    for name, source in files.items():
        package = name if source.stem == "__init__" else name.rsplit(".", 1)[0]
        edges = set()
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = from_base(node, package)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base
                           for a in node.names]
            else:
                continue
            for target in targets:
                while target not in files and "." in target:
                    target = target.rsplit(".", 1)[0]
                if target in files and target != name:
                    edges.add(target)
        graph[name] = edges
    return graph


def reached(graph: dict[str, set[str]], start: str) -> set[str]:
    """The modules that importing `start` imports, directly or not."""
    seen, todo = set(), [start]
    while todo:
        for nxt in graph[todo.pop()] - seen:
            seen.add(nxt)
            todo.append(nxt)
    return seen


def circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph`, or None."""
    done, active = set(), []

    def visit(node):
        if node in active:
            return [*active[active.index(node):], node]
        if node in done:
            return None
        active.append(node)
        for nxt in sorted(graph.get(node, ())):
            found = visit(nxt)
            if found:
                return found
        active.pop()
        done.add(node)
        return None

    for node in sorted(graph):
        found = visit(node)
        if found:
            return found
    return None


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


def test_no_module_of_mixioc_is_in_an_import_circle():
    """Lazy imports inside functions count: a circle that only works because one side imports
    late is still a circle."""
    found = circle(module_graph())
    assert found is None, f"import circle: {' -> '.join(found)}"


def test_the_circle_check_finds_a_circle_and_passes_a_tree():
    assert circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert circle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_reads_submodules_imported_through_their_package():
    graph = module_graph()
    assert "mixioc.tasks.actors" in graph["mixioc.tasks.gym"]  # `from mixioc.tasks import actors`
    assert "mixioc.tasks" not in graph["mixioc.tasks.gym"]
    assert "mixioc.core.fit" in graph["mixioc.experiments.fitting"]


FITTING = ("mixioc.core.fit", "mixioc.core.batched", "mixioc.core.losses",
           "mixioc.core.methods", "mixioc.core.encoder", "mixioc.core.minibatch",
           "mixioc.core.dynamics", "mixioc.core.joint", "mixioc.core.programs")
"""The fitting code: what trains a network on demonstrations (V, a policy, the dynamic
network, the encoder)."""


def test_no_task_module_reaches_the_fitting_code():
    """The tasks' rollouts (gym's episodes, the pendulum) call many fits' policies as one
    through `mixioc.core.chain`, never through the fitting modules; no task module imports
    those, directly or through another module."""
    graph = module_graph()
    tasks = [name for name in graph if name.startswith("mixioc.tasks")]
    assert "mixioc.tasks.episodes" in tasks and "mixioc.tasks.pendulum" in tasks
    for name in tasks:
        fitting = sorted(m for m in reached(graph, name)
                         if any(m == f or m.startswith(f + ".") for f in FITTING))
        assert not fitting, f"{name} reaches {fitting}"


SWEEP_ENGINE = ("blocks", "dynamics_table", "executors", "pages", "records", "report",
                "search", "sweep")
"""The modules of `mixioc.experiments` that run and report sweeps."""


def test_fitting_one_model_from_the_command_line_never_reaches_the_sweep_engine():
    """`mixioc fit` goes through the one path from files to a model
    (`mixioc.experiments.fitting`), never through the sweep's modules."""
    graph = module_graph()
    engine = {f"mixioc.experiments.{name}" for name in SWEEP_ENGINE}
    assert engine <= set(graph)
    assert "mixioc.experiments.fitting" in reached(graph, "mixioc.cli.fit")
    assert not engine & reached(graph, "mixioc.cli.fit"), engine & reached(graph,
                                                                           "mixioc.cli.fit")
    assert engine & reached(graph, "mixioc.cli.reproduce")  # the check can fail


LONG = 450
"""Lines above which a module must say, in its docstring, the one concept it holds."""


def test_a_long_module_says_which_one_concept_it_holds():
    for source in sorted(PACKAGE.rglob("*.py")):
        lines = source.read_text().count("\n")
        if lines > LONG:
            docstring = ast.get_docstring(ast.parse(source.read_text())) or ""
            assert "One concept:" in docstring, (
                f"{source.relative_to(PACKAGE)} has {lines} lines and its docstring names no "
                f"'One concept: ...'; split it, or say why it is one")


def test_the_old_gym_names_still_import():
    """The episode runner and the pools moved out of `mixioc.tasks.gym`; their old import
    path keeps working, as the same objects."""
    from mixioc.tasks import episodes, gym, pools

    old = ("TEST_SEED VALIDATION_SEED POOL_SEEDS POOL_STRIDE MAX_DEMONSTRATION_SEED SPLIT_SEEDS "
           "SEGMENT DEFAULT_STEPS make_env EnvSpec env_spec check_environment environments "
           "Episodes as_jax_policy jax_policy run_episodes evaluate flatten load_function "
           "record_episodes expert_pairs fall_segments SeedPool DataPools pool_seeds draw "
           "POOL_KINDS POOL_VERSION").split()  # every public name 030a271's gym.py defined
    for name in old:
        home = episodes if hasattr(episodes, name) else pools
        assert getattr(gym, name) is getattr(home, name), name
    assert gym.GymTask.__module__ == "mixioc.tasks.gym" and isinstance(gym.SIMULATOR_G, dict)


def test_the_readme_layout_names_every_module():
    """README's Layout section has a bullet per layer that names each of its modules, those
    of its sub-packages (`core/methods/`) included."""
    readme = (PACKAGE.parent / "README.md").read_text()
    layout = readme.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    bullets = {b.split("`", 2)[1]: b for b in layout.split("\n- ") if b.startswith("`mixioc/")}
    for layer in ("core", "tasks", "experiments", "cli"):
        bullet = bullets[f"mixioc/{layer}/"]
        modules = [p for p in (PACKAGE / layer).rglob("*.py") if p.stem != "__init__"]
        if layer == "cli":  # the sub-commands are named as such; the rest by file
            from mixioc.cli import COMMANDS

            commands = {module.__name__.rsplit(".", 1)[1] for module in COMMANDS.values()}
            modules = [p for p in modules if p.stem not in commands | {"__main__"}]
        missing = [p.name for p in modules if f"`{p.name}`" not in bullet]
        assert not missing, f"README's Layout misses mixioc/{layer}/{missing}"
