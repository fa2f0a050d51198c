"""dvc.yaml lists exactly the code each stage runs: the code deps of every stage equal the import closure
of its stage module (imports at module level and inside functions, followed through `pipeline` and
`stages`, package `__init__`s included, PEP 562 lazy names through their `_HOMES` table, and the homes of
a registry's records from the module that imports them by name), so an edit to
any file a stage runs reruns it, and an edit to a file it does not run does not. Computed with `ast`,
nothing is imported; fast."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "stages")  # the project's code a stage can run (stages never import the CLI)


def module_file(name: str) -> Path | None:
    """The file of a project module (`pipeline.flow.brox` -> pipeline/flow/brox.py), None outside it."""
    if name.split(".")[0] not in PACKAGES:
        return None
    path = ROOT.joinpath(*name.split("."))
    for candidate in (path / "__init__.py", path.with_suffix(".py")):
        if candidate.exists():
            return candidate
    return None


@cache
def lazy_homes(package: str) -> dict[str, str]:
    """A package's PEP 562 table `_HOMES = {name: submodule}` (names imported on first use), or {}."""
    init = module_file(package)
    if init is None or init.name != "__init__.py":
        return {}
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_HOMES" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


# Modules that import a registry record's home by name (`import_module`): each runs every home of the
# records of its package's registry (`FlowMethod(name, label, home, ...)`, `Architecture(name, label, home, ...)`).
RESOLVERS = {"pipeline/flow/dispatch.py": "pipeline.flow", "pipeline/models/build.py": "pipeline.models"}
RECORDS = ("FlowMethod", "Architecture")


@cache
def registry_homes(package: str) -> set[str]:
    """The modules named as `home` by the records a package's __init__ registers."""
    homes = set()
    for node in ast.walk(ast.parse(module_file(package).read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in RECORDS:
            home = next((k.value for k in node.keywords if k.arg == "home"), None) or node.args[2]
            homes.add(f"{package}.{ast.literal_eval(home)}")
    return homes


def imported_modules(path: Path) -> set[str]:
    """The project modules `path` imports anywhere in its body: `from a.b import c` imports a.b and,
    when c is a submodule (or a lazy name of a.b), that submodule; relative imports resolved against
    the file's package."""
    package = path.relative_to(ROOT).parent.parts
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else ()
            module = ".".join((*base, *([node.module] if node.module else [])))
            names.add(module)
            for alias in node.names:
                if module_file(f"{module}.{alias.name}"):
                    names.add(f"{module}.{alias.name}")
                elif alias.name in lazy_homes(module):
                    names.add(f"{module}.{lazy_homes(module)[alias.name]}")
    if str(path.relative_to(ROOT)) in RESOLVERS:
        names |= registry_homes(RESOLVERS[str(path.relative_to(ROOT))])
    return {name for name in names if module_file(name)}


def closure(module: str) -> set[str]:
    """Paths (relative to the project) of every file that importing `module` runs."""
    files: set[str] = set()
    pending = [module]
    while pending:
        name = pending.pop()
        parts = name.split(".")
        for depth in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__.py and a/b/__init__.py
            path = module_file(".".join(parts[:depth]))
            relative = str(path.relative_to(ROOT))
            if relative not in files:
                files.add(relative)
                pending.extend(imported_modules(path))
    return files


def stage_modules() -> dict[tuple[str, ...], str]:
    """`lsvo` command words ("flow", "compute") -> the stage module its function imports (stages.flow),
    read from lsvo_cli: `app.add_typer(flow_app, name="flow")` and `@command(flow_app, "compute")`."""
    groups = {"app": ()}
    for node in ast.walk(ast.parse((ROOT / "lsvo_cli" / "base.py").read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_typer":
            name = next(k.value.value for k in node.keywords if k.arg == "name")
            groups[node.args[0].id] = (name,)
    commands = {}
    for node in ast.parse((ROOT / "lsvo_cli" / "stages.py").read_text()).body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for decorator in node.decorator_list:
            if isinstance(decorator, ast.Call) and getattr(decorator.func, "id", None) == "command":
                words = (*groups[decorator.args[0].id], decorator.args[1].value)
                modules = [f"stages.{alias.name}" for inner in ast.walk(node)
                           if isinstance(inner, ast.ImportFrom) and inner.module == "stages" for alias in inner.names]
                assert len(modules) == 1, f"lsvo {' '.join(words)} imports {modules}: one stage module each"
                commands[words] = modules[0]
    return commands


def stage_command(cmd: str) -> tuple[str, ...]:
    """The command words of a dvc.yaml cmd: `lsvo flow compute --dataset x` -> ("flow", "compute")."""
    words = cmd.split()
    assert words[0] == "lsvo", f"stage command {cmd!r} is not an lsvo command"
    return tuple(w for w in words[1:] if not w.startswith("-") and "$" not in w)[:2]


STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_code_deps_are_the_import_closure_of_the_stage_module(stage):
    spec = STAGES[stage]
    commands = stage_modules()
    words = stage_command(spec["cmd"])
    words = words if words in commands else words[:1]
    runs = closure(commands[words])
    code_deps = {d for d in spec["deps"] if isinstance(d, str) and d.split("/")[0] in PACKAGES}
    missing = sorted(f for f in runs if not any(f == d or f.startswith(d + "/") for d in code_deps))
    unused = sorted(d for d in code_deps if not any(f == d or f.startswith(d + "/") for f in runs))
    assert not missing, f"dvc.yaml stage {stage} runs {missing} without listing it"
    assert not unused, f"dvc.yaml stage {stage} lists {unused}, which it never runs"


def test_the_closure_follows_function_level_and_lazy_imports():
    """The walk itself: stages.common imports pipeline.datasets inside a function; the flowstore package
    resolves names on first use through `_HOMES`."""
    assert "pipeline/datasets/__init__.py" in closure("stages.common")
    assert lazy_homes("pipeline.flowstore")["open_flow_group"] == "read"
    assert "pipeline/flowstore/read.py" in closure("stages.train")
    assert imported_modules(ROOT / "pipeline/flow/flownet/pretrain.py") >= {"pipeline.flow.flownet.checkpoints"}
    # the registries: their records' homes run where a method or network runs, not where the records are read
    assert registry_homes("pipeline.flow") == {"pipeline.flow.brox", "pipeline.flow.classic", "pipeline.flow.flownet"}
    assert registry_homes("pipeline.models") == {"pipeline.models.lsvo", "pipeline.models.stvo"}
    assert "pipeline/flow/brox.py" in closure("stages.flow") and "pipeline/flow/brox.py" not in closure("stages.raw")
    assert "pipeline/models/lsvo.py" in closure("stages.train") and "pipeline/models/lsvo.py" not in closure("stages.raw")
