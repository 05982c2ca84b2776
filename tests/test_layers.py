"""Import layers: no module of geovideo_bridge imports from a stage above its own.

Stages, low to high; a module may import its own stage and the stages below it:

    0  errors, atomic, animation, ffmpeg, presets, samples, metrics, extras, forked   (base tools)
    1  formats
    2  chart
    3  gim | repair
    4  container | coding   (siblings: neither imports the other; the pipeline joins them)
    5  pipeline
    6  compare | view | batch
    7  cli
    8  the package itself (geovideo_bridge/__init__.py, which loads names lazily)

So container never imports coding (nor coding container), gim never imports coding, and nothing
imports cli, compare or view but cli. Every import counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "geovideo_bridge"
STAGES = {
    **dict.fromkeys(("errors", "atomic", "animation", "ffmpeg", "presets", "samples", "metrics", "extras",
                      "forked"), 0),
    "formats": 1, "chart": 2, "gim": 3, "repair": 3, "container": 4, "coding": 4, "pipeline": 5, "compare": 6,
    "view": 6, "batch": 6, "cli": 7, "": 8,
}
SIBLINGS = {frozenset(("container", "coding")), frozenset(("gim", "repair")), frozenset(("compare", "view"))}


def module_name(path: Path) -> str:
    """geovideo_bridge/coding/x265.py -> "geovideo_bridge.coding.x265" (a package: its folder's name)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names of the geovideo_bridge modules (or names in them) that ``source`` imports."""
    package = module if is_package else module.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
                names.update([prefix] if node.module else (f"{prefix}.{a.name}" for a in node.names))
            else:
                names.add(node.module)
    return {n for n in names if n == "geovideo_bridge" or n.startswith("geovideo_bridge.")}


def stage(name: str) -> str:
    """The stage of a module: its first component under geovideo_bridge ("" for the package)."""
    return name.split(".")[1] if "." in name else ""


def violations(module: str, names: set[str]) -> list[str]:
    """"A -> B" for each import of ``module`` that reaches above its stage or into a sibling."""
    own = stage(module)
    bad = []
    for name in sorted(names):
        other = stage(name)
        if other == own:
            continue
        if STAGES[other] > STAGES[own] or frozenset((own, other)) in SIBLINGS:
            bad.append(f"{module} -> {name}")
    return bad


def modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_stage():
    unknown = {stage(module_name(p)) for p in modules()} - set(STAGES)
    assert not unknown, f"place these in STAGES (and the docstring): {sorted(unknown)}"


def test_no_module_imports_from_a_stage_above_its_own():
    found = []
    for path in modules():
        module = module_name(path)
        found += violations(module, imported(path.read_text(), module, path.name == "__init__.py"))
    assert found == []


@pytest.mark.parametrize("module, source, bad", [
    ("geovideo_bridge.container.sideband", "from ..coding import CODECS", True),      # the cycle issue 11 cut
    ("geovideo_bridge.coding.ffv1", "def f():\n    from ..container.mkv import x", True),  # inside a function
    ("geovideo_bridge.gim.levels", "import geovideo_bridge.coding.sequence", True),
    ("geovideo_bridge.pipeline.pack", "from ..cli import main", True),
    ("geovideo_bridge.formats.objply", "from ..compare import measure", True),
    ("geovideo_bridge.pipeline", "from .pack import pack", False),                     # a package's own module
    ("geovideo_bridge.pipeline.pack", "from ..coding import get_codec\nfrom ..container import track", False),
    ("geovideo_bridge.container.track", "from .blocktrack import BlockTrack\nfrom ..ffmpeg import probe", False),
])
def test_the_checker_sees_upward_and_sibling_imports(module, source, bad):
    is_package = module == "geovideo_bridge.pipeline"
    assert bool(violations(module, imported(source, module, is_package))) is bad
