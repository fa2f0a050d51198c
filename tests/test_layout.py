"""The layout shows the flow: imports run from higher layers to lower ones only (docs/architecture.md),
no stage imports another stage, and the library never imports the stages, the CLI or the configuration
(`pipeline.config` reads params.yaml for the stages, which pass values in: its place is the top)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# pipeline's modules and subpackages, lowest first: a module may import only its own layer and below.
LAYERS = ("errors", "io", "geometry", "imaging", "flowcolor", "schedule", "versions", "datasets", "frames",
          "variants", "flow", "flowstore", "models", "experiments", "vo", "references", "evaluation", "config")


def imports(path: Path) -> set[str]:
    """Every module `path` imports (at the top or inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
    return names


def layer(module: str) -> int:
    return LAYERS.index(module.split(".")[1])


LIBRARY = sorted((ROOT / "pipeline").rglob("*.py"))


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: str(p.relative_to(ROOT)))
def test_library_imports_run_downwards(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    if len(parts) < 2 or parts[1] == "__init__":
        return
    own = layer(".".join(parts))
    for module in imports(path):
        assert not module.startswith(("stages", "lsvo_cli")), f"{path.name} imports {module}"
        assert module != "pipeline.config" or parts[1] == "config", f"{path.relative_to(ROOT)} imports {module}"
        if module.startswith("pipeline."):
            assert layer(module) <= own, f"{path.relative_to(ROOT)} ({LAYERS[own]}) imports {module}"


def test_every_library_module_has_a_layer():
    tops = {p.relative_to(ROOT / "pipeline").parts[0].removesuffix(".py") for p in LIBRARY}
    assert tops - {"__init__"} == set(LAYERS)


def test_no_stage_imports_another_stage():
    for path in sorted((ROOT / "stages").glob("*.py")):
        others = {m for m in imports(path) if m.startswith("stages") and m != "stages.common"}
        assert not others, f"{path.name} imports {others}"
        assert not any(m.startswith("lsvo_cli") for m in imports(path)), path.name
