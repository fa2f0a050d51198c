"""dvc.yaml's code deps as the code runs them: each stage lists the import closure of its stage module.

The closure follows imports at module level and inside functions through `pipeline` and `stages`,
package `__init__`s included, PEP 562 lazy names through their package's `_HOMES` table, and the
homes of a registry's records from the module that imports them by name (`RESOLVERS`). It is
computed with `ast`: nothing is imported. `lsvo dvc-yaml` checks dvc.yaml against it, `rewrite`
replaces each stage's code deps (a folder stands for all its files when the stage runs every one
of them) and leaves every other line as it was; tests/test_dvc_yaml.py runs the check.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import yaml

PACKAGES = ("pipeline", "stages")  # the project's code a stage can run (stages never import the CLI)
# Modules that import a registry record's home by name (`import_module`): each runs every home of the
# records of its package's registry (`FlowMethod(name, label, home, ...)`, `Architecture(name, label, home, ...)`).
RESOLVERS = {"pipeline/flow/dispatch.py": "pipeline.flow", "pipeline/models/build.py": "pipeline.models"}
RECORDS = ("FlowMethod", "Architecture")


def module_file(root: Path, name: str) -> Path | None:
    """The file of a project module (`pipeline.flow.brox` -> pipeline/flow/brox.py), None outside it."""
    if name.split(".")[0] not in PACKAGES:
        return None
    path = root.joinpath(*name.split("."))
    for candidate in (path / "__init__.py", path.with_suffix(".py")):
        if candidate.exists():
            return candidate
    return None


def parse(path: Path) -> ast.Module:
    """`path`'s syntax tree, parsed once per version of the file (its modification time and size)."""
    stat = path.stat()
    return _parsed(path, stat.st_mtime_ns, stat.st_size)


@cache
def _parsed(path: Path, mtime_ns: int, size: int) -> ast.Module:
    return ast.parse(path.read_text())


def imported_names(root: Path, path: Path) -> frozenset[str]:
    """`imported_modules` of one version of a file (the closure walks the same files for every stage)."""
    stat = path.stat()
    return _imported(root, path, stat.st_mtime_ns, stat.st_size)


@cache
def lazy_homes(root: Path, package: str) -> dict[str, str]:
    """A package's PEP 562 table `_HOMES = {name: submodule}` (names imported on first use), or {}."""
    init = module_file(root, package)
    if init is None or init.name != "__init__.py":
        return {}
    for node in parse(init).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_HOMES" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


@cache
def registry_homes(root: Path, package: str) -> frozenset[str]:
    """The modules named as `home` by the records a package's __init__ registers."""
    homes = set()
    for node in ast.walk(parse(module_file(root, package))):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in RECORDS:
            home = next((k.value for k in node.keywords if k.arg == "home"), None) or node.args[2]
            homes.add(f"{package}.{ast.literal_eval(home)}")
    return frozenset(homes)


def imported_modules(root: Path, path: Path) -> set[str]:
    """The project modules `path` imports anywhere in its body: `from a.b import c` imports a.b and,
    when c is a submodule (or a lazy name of a.b), that submodule; relative imports resolved against
    the file's package."""
    package = path.relative_to(root).parent.parts
    names: set[str] = set()
    for node in ast.walk(parse(path)):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else ()
            module = ".".join((*base, *([node.module] if node.module else [])))
            names.add(module)
            for alias in node.names:
                if module_file(root, f"{module}.{alias.name}"):
                    names.add(f"{module}.{alias.name}")
                elif alias.name in lazy_homes(root, module):
                    names.add(f"{module}.{lazy_homes(root, module)[alias.name]}")
    if path.relative_to(root).as_posix() in RESOLVERS:
        names |= registry_homes(root, RESOLVERS[path.relative_to(root).as_posix()])
    return {name for name in names if module_file(root, name)}


@cache
def _imported(root: Path, path: Path, mtime_ns: int, size: int) -> frozenset[str]:
    return frozenset(imported_modules(root, path))


def closure(root: Path, module: str) -> set[str]:
    """Paths (relative to `root`) of every file that importing `module` runs."""
    files: set[str] = set()
    pending = [module]
    while pending:
        parts = pending.pop().split(".")
        for depth in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__.py and a/b/__init__.py
            path = module_file(root, ".".join(parts[:depth]))
            relative = path.relative_to(root).as_posix()
            if relative not in files:
                files.add(relative)
                pending.extend(imported_names(root, path))
    return files


def stage_modules(root: Path) -> dict[tuple[str, ...], str]:
    """`lsvo` command words ("flow", "compute") -> the stage module its function imports (stages.flow),
    read from lsvo_cli: `app.add_typer(flow_app, name="flow")` and `@command(flow_app, "compute")`."""
    groups = {"app": ()}
    for node in ast.walk(ast.parse((root / "lsvo_cli" / "base.py").read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_typer":
            name = next(k.value.value for k in node.keywords if k.arg == "name")
            groups[node.args[0].id] = (name,)
    commands = {}
    for node in ast.parse((root / "lsvo_cli" / "stages.py").read_text()).body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for decorator in node.decorator_list:
            if isinstance(decorator, ast.Call) and getattr(decorator.func, "id", None) == "command":
                words = (*groups[decorator.args[0].id], decorator.args[1].value)
                modules = [f"stages.{alias.name}" for inner in ast.walk(node)
                           if isinstance(inner, ast.ImportFrom) and inner.module == "stages" for alias in inner.names]
                if len(modules) != 1:
                    raise ValueError(f"lsvo {' '.join(words)} imports {modules}: one stage module each")
                commands[words] = modules[0]
    return commands


def stage_command(cmd: str) -> tuple[str, ...]:
    """The command words of a dvc.yaml cmd: `lsvo flow compute --dataset x` -> ("flow", "compute")."""
    words = cmd.split()
    if words[0] != "lsvo":
        raise ValueError(f"stage command {cmd!r} is not an lsvo command")
    return tuple(w for w in words[1:] if not w.startswith("-") and "$" not in w)[:2]


def stage_closure(root: Path, cmd: str) -> set[str]:
    """The files a dvc.yaml stage's command runs."""
    commands = stage_modules(root)
    words = stage_command(cmd)
    return closure(root, commands[words if words in commands else words[:1]])


def is_code(dep: object) -> bool:
    return isinstance(dep, str) and dep.split("/")[0] in PACKAGES


def problems(root: Path) -> list[str]:
    """One line per stage of root/dvc.yaml whose code deps miss a file it runs or list one it never runs."""
    lines = []
    for name, spec in yaml.safe_load((root / "dvc.yaml").read_text())["stages"].items():
        runs = stage_closure(root, spec["cmd"])
        listed = {d for d in spec.get("deps", []) if is_code(d)}
        missing = sorted(f for f in runs if not any(f == d or f.startswith(d + "/") for d in listed))
        unused = sorted(d for d in listed if not any(f == d or f.startswith(d + "/") for f in runs))
        if missing:
            lines.append(f"dvc.yaml stage {name} runs {', '.join(missing)} without listing it")
        if unused:
            lines.append(f"dvc.yaml stage {name} lists {', '.join(unused)}, which it never runs")
    return lines


def listed_deps(root: Path, files: set[str]) -> list[str]:
    """`files` as dvc.yaml lists them: a folder for one whose every .py file is run, stages first."""
    out = set(files)
    for folder in sorted({str(Path(f).parent) for f in files}, key=lambda d: d.count("/")):
        if folder not in PACKAGES and {p.relative_to(root).as_posix() for p in (root / folder).rglob("*.py")} <= files:
            out = {f for f in out if not f.startswith(folder + "/")} | {folder}
    out = {f for f in out if not any(f != d and f.startswith(d + "/") for d in out)}
    first = ("stages/__init__.py", "pipeline/__init__.py")
    return sorted(out, key=lambda d: (not d.startswith("stages/"), d not in first, d))


def rewrite(root: Path, text: str | None = None) -> str:
    """`text` (default: root/dvc.yaml's) with each stage's code deps replaced by its closure (`listed_deps`),
    at the place of its first code dep; every other line kept."""
    text = (root / "dvc.yaml").read_text() if text is None else text
    text = text.splitlines(keepends=True)
    stages = yaml.safe_load("".join(text))["stages"]
    out: list[str] = []
    current, in_deps, written = None, False, False
    for line in text:
        bare = line.rstrip("\n")
        if bare.startswith("  ") and not bare.startswith("   ") and bare.strip().endswith(":"):
            current, in_deps = bare.strip()[:-1], False
        if bare.strip() == "deps:" and current in stages:
            in_deps, written = True, False
        elif in_deps and bare.startswith("      - "):
            if is_code(bare[8:].strip()):
                if not written:
                    out += [f"      - {d}\n" for d in listed_deps(root, stage_closure(root, stages[current]["cmd"]))]
                    written = True
                continue
        elif in_deps and not bare.startswith("        "):
            in_deps = False
        out.append(line)
    return "".join(out)
