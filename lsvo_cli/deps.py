"""dvc.yaml's code deps as the code runs them: each stage depends on its stage module's code fingerprint.

The closure of a stage module is every file importing it runs: imports at module level and inside
functions through `pipeline` and `stages`, package `__init__`s included, PEP 562 lazy names through
their package's `_HOMES` table, and the homes of a registry's records from the module that imports
them by name (`RESOLVERS`). It is computed with `ast`: nothing is imported.

The `code` stage (`lsvo code`, the first of dvc.yaml; its deps requirements.lock and the folders
lsvo_cli, pipeline and stages) writes one fingerprint a stage module, ``data/code/<module>.txt``: the
md5 and path of requirements.lock, of the CLI files a stage command runs (`CLI_FILES` and what they
import) and of each file of the closure (``md5sum -c`` reads it). Every
other stage depends on its module's fingerprint instead of listing the files, so an edit to a file a
stage runs reruns it, an edit to any other file does not, and a new import needs no edit of dvc.yaml.
DVC rewrites the whole dvc.lock around every stage it runs (a pure-Python round trip): the file
lists kept it at 5,820 lines and 3.7 s a rewrite, one fingerprint a stage at a third of that.
`lsvo dvc-yaml` checks dvc.yaml (`problems`), `rewrite` puts each stage's fingerprint in place of
its code deps and leaves every other line as it was; tests/test_dvc_yaml.py runs the check.
"""

from __future__ import annotations

import ast
import hashlib
from functools import cache
from pathlib import Path

import yaml

from pipeline.errors import InputError

PACKAGES = ("pipeline", "stages")  # the project's code a stage can run (stages never import the CLI)
LOCK = "requirements.lock"  # the library versions every stage runs with
CODE_DIR = "data/code"  # the fingerprints, the `code` stage's output
CODE_COMMAND = "lsvo code"
# What every stage command runs before its stage module: the app, the one-line-error wrapper, the commands.
CLI_FILES = ("lsvo_cli/__init__.py", "lsvo_cli/base.py", "lsvo_cli/stages.py")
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
                    raise InputError(f"lsvo_cli/stages.py: lsvo {' '.join(words)} imports {modules}: one stage module each")
                commands[words] = modules[0]
    return commands


def stage_command(cmd: str) -> tuple[str, ...]:
    """The command words of a dvc.yaml cmd: `lsvo flow compute --dataset x` -> ("flow", "compute")."""
    words = cmd.split()
    if words[0] != "lsvo":
        raise InputError(f"dvc.yaml: stage command {cmd!r} is not an lsvo command")
    return tuple(w for w in words[1:] if not w.startswith("-") and "$" not in w)[:2]


def stage_module(root: Path, cmd: str) -> str:
    """The stage module a dvc.yaml stage's command runs: `lsvo flow compute ...` -> stages.flow."""
    commands = stage_modules(root)
    words = stage_command(cmd)
    for key in (words, words[:1]):
        if key in commands:
            return commands[key]
    raise InputError(f"dvc.yaml: {cmd!r} is not a stage command of lsvo_cli/stages.py")


def cli_closure(root: Path) -> set[str]:
    """The CLI files every stage command runs and the closure of the project modules they import, the
    stage modules that stages.py imports inside its commands (one a command) left out."""
    stage_names = set(stage_modules(root).values())
    files = set(CLI_FILES)
    for path in CLI_FILES:
        for name in imported_modules(root, root / path) - stage_names:
            files |= closure(root, name)
    return files


def is_code(dep: object) -> bool:
    """A dep that stands for code: a project file, requirements.lock or a fingerprint."""
    return isinstance(dep, str) and (dep.split("/")[0] in PACKAGES or dep == LOCK or dep.startswith(CODE_DIR + "/"))


def fingerprint_path(module: str) -> str:
    """Where the `code` stage writes a stage module's fingerprint: stages.flow -> data/code/flow.txt."""
    return f"{CODE_DIR}/{module.rsplit('.', 1)[-1]}.txt"


def stage_fingerprint(root: Path, cmd: str) -> str:
    """The fingerprint a dvc.yaml stage's command depends on."""
    return fingerprint_path(stage_module(root, cmd))


def fingerprints(root: Path) -> dict[str, str]:
    """Fingerprint path (relative to root) -> its text, for every stage module an `lsvo` command runs:
    `md5  path` lines (``md5sum``'s format) of requirements.lock, then, sorted, the CLI a stage command
    runs (`cli_closure`) and the module's closure. Each file is read once."""
    for cached in (_parsed, _imported, lazy_homes, registry_homes):  # the files may have changed in this process
        cached.cache_clear()
    cli = cli_closure(root)
    files = {module: [LOCK, *sorted(closure(root, module) | cli)] for module in sorted(set(stage_modules(root).values()))}
    md5 = {f: hashlib.md5((root / f).read_bytes()).hexdigest() for f in set().union(*files.values())}
    return {fingerprint_path(module): "".join(f"{md5[f]}  {f}\n" for f in listed) for module, listed in files.items()}


def problems(root: Path) -> list[str]:
    """One line per stage of root/dvc.yaml whose code deps are not exactly its module's fingerprint."""
    lines = []
    for name, spec in yaml.safe_load((root / "dvc.yaml").read_text())["stages"].items():
        if spec["cmd"] == CODE_COMMAND:
            continue
        want = stage_fingerprint(root, spec["cmd"])
        listed = [d for d in spec.get("deps", []) if is_code(d)]
        if listed != [want]:
            others = ", ".join(d for d in listed if d != want)
            lines.append(f"dvc.yaml stage {name} " + (f"lists {others} as code, not only {want}" if others
                                                       else f"does not depend on {want}, the code it runs"))
    return lines


def rewrite(root: Path, text: str | None = None) -> str:
    """`text` (default: root/dvc.yaml's) with each stage's code deps replaced by its fingerprint, the first
    of its deps (a `deps:` list added after its cmd where it has none); every other line kept."""
    text = (root / "dvc.yaml").read_text() if text is None else text
    lines = text.splitlines(keepends=True)
    stages = yaml.safe_load(text)["stages"]
    out: list[str] = []
    current, in_deps = None, False
    for line in lines:
        bare = line.rstrip("\n")
        if bare.startswith("  ") and not bare.startswith("   ") and bare.strip().endswith(":"):
            current, in_deps = bare.strip()[:-1], False
        coded = current in stages and stages[current]["cmd"] != CODE_COMMAND
        if coded and bare.strip() == "deps:":
            in_deps = True
            out += [line, f"      - {stage_fingerprint(root, stages[current]['cmd'])}\n"]
            continue
        if in_deps and bare.startswith("      - ") and is_code(bare[8:].strip()):
            continue
        if in_deps and not bare.startswith("      "):
            in_deps = False
        out.append(line)
        if coded and bare.startswith("    cmd:") and "deps" not in stages[current]:
            out += ["    deps:\n", f"      - {stage_fingerprint(root, stages[current]['cmd'])}\n"]
    return "".join(out)
