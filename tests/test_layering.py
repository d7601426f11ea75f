"""The package's import layering: readers -> feedback -> feasible set -> solvers -> audit -> report -> command.

Every import of every module (module-level and lazy ones inside functions) is read from the source
with ``ast``; each subpackage may import only the layers below it, so there is no cycle between
subpackages, and the core (model, solvers, auditing) reaches no face (io, the command, plots, the
cluster) nor any optional dependency.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "robrel_torch"

#: What each part may import (besides itself); the faces at the top may import anything.
ALLOWED = {
    "errors": set(),
    "model": {"errors"},
    "solvers": {"errors", "model"},
    "auditing": {"errors", "model", "solvers"},
    "testing": {"errors", "model"},
    "training": {"errors", "model", "solvers", "auditing"},
    "finite_sample": {"errors", "model", "solvers", "auditing", "testing"},
    "text": {"errors", "model", "solvers", "auditing"},
    "io": {"errors", "model", "solvers", "auditing", "training", "finite_sample", "text", "testing"},  # testing: generated_bundle
}
FACES = {"__init__", "__main__", "app", "cli", "plots", "distributed"}
CORE = ("model", "solvers", "auditing")
#: Third-party packages the core must never import (optional extras, or the faces' own needs).
FORBIDDEN_IN_CORE = ("dask", "gymnasium", "imitation", "matplotlib", "pandas", "pyarrow", "sentence_transformers",
                     "tqdm")


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        yield path, rel.parts


def _imports(path: Path, parts: tuple[str, ...]) -> list[str]:
    """Absolute dotted names of everything ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = ("robrel_torch",) + parts[:-1] if parts[-1] != "__init__" else ("robrel_torch",) + parts[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                mod = ".".join(base + ((node.module,) if node.module else ()))
            else:
                mod = node.module or ""
            out.append(mod)
            out += [f"{mod}.{a.name}" for a in node.names]  # `from . import lp` imports a module
    return out


def _part(parts: tuple[str, ...]) -> str:
    return parts[0] if len(parts) > 1 else parts[0]


def _internal_part(name: str) -> str | None:
    bits = name.split(".")
    if bits[0] != "robrel_torch" or len(bits) < 2:
        return None
    return bits[1]


KNOWN = set(ALLOWED) | FACES


@pytest.mark.parametrize("path,parts", list(_modules()), ids=lambda x: "/".join(x) if isinstance(x, tuple) else "")
def test_module_imports_only_lower_layers(path, parts):
    part = _part(parts)
    assert part in KNOWN, f"{'/'.join(parts)}: {part!r} is not in the layer table of this test; add it"
    if part in FACES:
        return
    bad = []
    for name in _imports(path, parts):
        target = _internal_part(name)
        if target is not None and target != part and target in KNOWN and target not in ALLOWED[part]:
            bad.append(name)
        if part in CORE and name.split(".")[0] in FORBIDDEN_IN_CORE:
            bad.append(name)
    assert not bad, f"robrel_torch/{'/'.join(parts)}.py ({part}) imports {sorted(set(bad))}"


def test_the_layer_table_has_no_cycle():
    seen: dict[str, int] = {}

    def depth(p: str, stack: tuple[str, ...] = ()) -> int:
        assert p not in stack, f"cycle {' -> '.join(stack + (p,))}"
        if p not in seen:
            seen[p] = 1 + max((depth(q, stack + (p,)) for q in ALLOWED[p]), default=0)
        return seen[p]

    for p in ALLOWED:
        depth(p)


def test_importing_the_package_loads_no_optional_dependency():
    """``import robrel_torch`` stays light: no extra, no pandas, no scipy (the LP imports it when it runs).
    (tqdm is not checked here: torch itself imports it.)"""
    lazy = tuple(m for m in FORBIDDEN_IN_CORE if m != "tqdm") + ("scipy",)
    code = ("import sys, robrel_torch, robrel_torch.solvers.table, robrel_torch.auditing.pipeline; "
            f"bad = [m for m in {lazy!r} if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
