"""House rules checked over the source: CAD-free imports, short functions.

CAD-free, in the imports: reconstruction (`recon/`), the splat rasterizer (`splat/`), view
selection (`views/`), generation (`generate/`), the pose network (`pose/`) and refinement
(`refine/`) never reach the GT mesh renderer (`meshrender/`) or the mesh loader.

The check walks the package's import graph with `ast` (module-level and function-level imports
alike, relative imports resolved) and follows it transitively, so a CAD-free module cannot reach
`meshrender/` through a helper either; it also refuses any use of the BOP mesh loader
(`load_ply`) or of a dataset's models folder (`model_path`, `models_dir`) in those modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "sgpose_cli"
CAD_FREE = ("recon", "splat", "views", "generate", "pose", "refine")
FORBIDDEN_MODULES = ("sgpose_cli.meshrender",)
FORBIDDEN_NAMES = {"load_ply", "model_path", "models_dir"}


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_and_names(source: str, module: str, is_pkg: bool = False
                      ) -> tuple[set[str], set[str]]:
    """(modules imported anywhere in the source, forbidden names it imports or uses)."""
    tree = ast.parse(source)
    mods: set[str] = set()
    names: set[str] = set()
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                root = base[:len(base) - node.level + 1]
                src = ".".join(root + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            mods.add(src)
            for a in node.names:   # `from pkg import mod` imports a module too
                mods.add(f"{src}.{a.name}")
                if a.name in FORBIDDEN_NAMES:
                    names.add(a.name)
        elif isinstance(node, ast.Attribute) and node.attr in FORBIDDEN_NAMES:
            names.add(node.attr)
    return mods, names


def import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """sgpose_cli module -> the sgpose_cli modules it imports; module -> forbidden names."""
    files = {module_name(p): p for p in PKG.rglob("*.py")}
    graph, names = {}, {}
    for mod, path in files.items():
        found, nm = imports_and_names(path.read_text(), mod, path.name == "__init__.py")
        graph[mod] = {m for m in found if m in files}
        names[mod] = nm
    return graph, names


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        for n in graph.get(m, ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def cad_violations(graph: dict[str, set[str]], names: dict[str, set[str]]) -> list[str]:
    out = []
    for mod in sorted(graph):
        if mod.split(".")[1:2] and mod.split(".")[1] in CAD_FREE:
            bad = sorted(m for m in reachable(graph, mod) if m.startswith(FORBIDDEN_MODULES))
            if bad:
                out.append(f"{mod} reaches {bad[0]}")
            if names[mod]:
                out.append(f"{mod} uses {sorted(names[mod])[0]}")
    return out


def test_cad_free_packages_never_reach_the_gt_mesh_code():
    graph, names = import_graph()
    assert any(m.startswith("sgpose_cli.recon.") for m in graph)   # the walk found them
    assert cad_violations(graph, names) == []


def test_the_check_catches_a_direct_a_transitive_and_a_loader_use():
    """A meshrender import in recon/, one through a helper module, and a load_ply call fail."""
    graph, names = import_graph()
    g = {k: set(v) for k, v in graph.items()}
    mods, _ = imports_and_names("def f():\n    from ..meshrender.render import render_meshes\n",
                                "sgpose_cli.recon.trainer")
    assert "sgpose_cli.meshrender.render" in mods
    g["sgpose_cli.recon.trainer"] |= {m for m in mods if m in graph}
    assert any(v.startswith("sgpose_cli.recon.trainer reaches sgpose_cli.meshrender")
               for v in cad_violations(g, names))
    g = {k: set(v) for k, v in graph.items()}
    g["sgpose_cli.recon.losses"].add("sgpose_cli.metrics.recon_eval")   # imports meshrender
    assert any(v.startswith("sgpose_cli.recon.losses reaches") for v in cad_violations(g, names))
    _, nm = imports_and_names("from sgpose_cli.bop import io\nm = io.load_ply('x.ply')\n",
                              "sgpose_cli.splat.view")
    assert nm == {"load_ply"}


# The library's layers: data flows dataset -> views -> object Gaussian -> training data -> pose
# model -> results, so a package never reaches (directly or through a helper) one above it;
# `pipeline/` and `cli/` sit above every library package.
STEP_LAYERS = ("sgpose_cli.pipeline", "sgpose_cli.cli")
NEVER_REACHES = {
    "geometry": ("bop", "splat", "recon", "views", "generate", "pose", "metrics"),
    "bop": ("splat", "recon", "views", "generate", "pose", "metrics"),
    "splat": ("recon", "views", "generate", "pose", "metrics"),
    "generate": ("pose", "recon", "metrics"),
    "pose": ("generate", "recon", "views", "metrics", "refine"),
    "refine": ("generate", "recon", "views", "metrics"),
}


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for mod in sorted(graph):
        pkg = mod.split(".")[1] if mod.count(".") else ""
        if pkg in ("pipeline", "cli", "__main__") or mod.count(".") == 0:   # __main__: `sgpose`
            continue
        above = STEP_LAYERS + tuple(f"sgpose_cli.{p}" for p in NEVER_REACHES.get(pkg, ()))
        bad = sorted(m for m in reachable(graph, mod) if m.startswith(above))
        if bad:
            out.append(f"{mod} reaches {bad[0]}")
    return out


def test_library_packages_never_reach_a_layer_above():
    """pose/ trains on the export alone (never generate/'s internals), generate/ and pose/ share
    the object Gaussian through splat/, and no library module reaches pipeline/ or cli/."""
    graph, _ = import_graph()
    assert layer_violations(graph) == []
    g = {k: set(v) for k, v in graph.items()}
    g["sgpose_cli.pose.data"].add("sgpose_cli.generate.export")
    assert any(v.startswith("sgpose_cli.pose.data reaches sgpose_cli.generate.")
               for v in layer_violations(g))


def test_functions_stay_short_outside_the_numba_kernels():
    """House rule: no function over 60 lines, except compiled numba kernels (one loop each)."""
    long = []
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                kernel = any("njit" in ast.unparse(d) for d in node.decorator_list)
                if node.end_lineno - node.lineno + 1 > 60 and not kernel:
                    long.append(f"{module_name(path)}.{node.name}")
    assert long == []
