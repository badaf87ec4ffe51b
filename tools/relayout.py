"""The import rewrite of the package layout of issue 20, kept as the record of what moved where.

    python tools/relayout.py --move              # git mv the modules (skips what moved already)
    python tools/relayout.py FILE...             # rewrite imports and mentions in these files

Run it on code written against the old layout (a branch from before the move) to bring its
imports up to date. The rewrite is idempotent: a file that already uses the new paths is left as it is, so it can
be run again on files that changed meanwhile. It rewrites
- `from surfacenet_addon.old import a, b` and `from surfacenet_addon import old` (names that
  moved between modules go to their new module; a renamed name is renamed in the file too),
- relative imports inside the package, resolved from where the file was before the move and
  written again at the right depth from where it is now,
- every dotted `surfacenet_addon.old...` mention (`import ... as`, `-m surfacenet_addon.old`,
  monkeypatch strings), and `surfacenet_addon/old.py` paths (in .md files too).
"""
from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import sys
import tokenize

PKG = "surfacenet_addon"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: old module (below surfacenet_addon) → new module.
MOVES = {
    "camera": "geometry.camera",
    "volume": "geometry.volume",
    "footprint": "geometry.footprint",
    "images": "io.images",
    "image_intrinsics": "io.image_intrinsics",
    "ply": "io.ply",
    "result_cache": "io.result_cache",
    "candidate_spool": "io.candidate_spool",
    "output_paths": "io.output_paths",
    "cache_folders": "io.cache_folders",
    "datasets": "io.datasets",
    "colored_voxel_cube": "network.colored_voxel_cube",
    "surfacenet": "network.surfacenet",
    "inference": "network.inference",
    "weights": "network.weights",
    "runtime": "network.runtime",
    "cpu_features": "network.cpu_features",
    "network_frame": "network.network_frame",
    "cube_batch": "network.cube_batch",
    "view_pairs": "view_selection.geometric",
    "view_embedding": "view_selection.embedding",
    "pair_weighting": "view_selection.planner",
    "rejection": "view_selection.rejection",
    "visibility": "view_selection.visibility",
    "fusion": "extraction.fusion",
    "thinning": "extraction.ray_pooling",
    "adaptive_threshold": "extraction.adaptive_threshold",
    "subvoxel": "extraction.subvoxel",
    "surface_extraction": "extraction.surface_extraction",
    "surface_mesh": "extraction.surface_mesh",
    "synthetic_scene": "training.synthetic_scene",
}

#: names that left their module for another one: old module → {name: new module}.
NAME_MOVES = {
    "pair_weighting": {n: "view_selection.weighting" for n in (
        "PairWeightConfig", "PairWeightNet", "cube_softmax", "pair_scores", "top_pairs",
        "candidate_pairs", "pair_distances")},
    "view_embedding": {n: "view_selection.models" for n in (
        "ViewPairModels", "save_view_pair_weights", "load_view_pair_weights",
        "default_view_pair_weights", "SHIPPED_VIEW_PAIRS", "FORMAT", "VERSION")},
    "rejection": {n: "training.rejection_fit" for n in ("fit_logistic", "surface_voxels_per_cube")},
}

#: renamed names: old module → {old name: new name}.
RENAMES = {
    "thinning": {"thin": "threshold_and_pool"},
}

#: Blender-layer modules that moved into the core (old dotted path from the repository root).
ROOT_MOVES = {
    "operators.worker_run": f"{PKG}.worker_client",
    "operators.estimate": f"{PKG}.run_estimate",
}

# Files, below the repository root, that the --move step renames.
FILE_MOVES = {f"{PKG}/{o.replace('.', '/')}.py": f"{PKG}/{n.replace('.', '/')}.py" for o, n in MOVES.items()
              if o != "datasets"}
FILE_MOVES[f"{PKG}/datasets"] = f"{PKG}/io/datasets"
FILE_MOVES["operators/worker_run.py"] = f"{PKG}/worker_client.py"


def absolute(old: str) -> str:
    return f"{PKG}.{old}"


def full_moves() -> dict[str, str]:
    """Absolute old module → absolute new module (submodules of a moved package included)."""
    out = {absolute(o): absolute(n) for o, n in MOVES.items()}
    out.update(ROOT_MOVES)
    return out


ABS_MOVES = full_moves()
#: Moved packages (folders whose paths move too).
PACKAGES = {absolute("datasets")}
ABS_NAME_MOVES = {absolute(o): {k: absolute(v) for k, v in d.items()} for o, d in NAME_MOVES.items()}
ABS_RENAMES = {absolute(o): d for o, d in RENAMES.items()}


def map_module(mod: str) -> str | None:
    """New absolute name of an old absolute module (or of a submodule of a moved package)."""
    parts = mod.split(".")
    for k in range(len(parts), 0, -1):
        head = ".".join(parts[:k])
        if head in ABS_MOVES:
            return ".".join([ABS_MOVES[head]] + parts[k:])
    return None


def existing_modules() -> set[str]:
    """Absolute names of the modules and packages that exist now below the package."""
    out = set()
    base = os.path.join(ROOT, PKG)
    for d, dirs, files in os.walk(base):
        dirs[:] = [x for x in dirs if not x.startswith((".", "__"))]
        rel = os.path.relpath(d, ROOT).replace(os.sep, ".")
        if "__init__.py" in files:
            out.add(rel)
        out.update(f"{rel}.{f[:-3]}" for f in files if f.endswith(".py") and f != "__init__.py")
    return out


EXISTING = existing_modules()


def module_of(path: str) -> str | None:
    """Absolute module name of a file below the repository root (None outside a package)."""
    rel = os.path.relpath(os.path.abspath(path), ROOT)
    if not rel.endswith(".py") or rel.startswith(".."):
        return None
    mod = rel[:-3].replace(os.sep, ".")
    return mod[: -len(".__init__")] if mod.endswith(".__init__") else mod


def package_of(mod: str, path: str) -> str:
    return mod if path.endswith("__init__.py") else mod.rsplit(".", 1)[0]


def old_module_of(mod: str) -> str:
    """Where the module at `mod` was before the move."""
    inverse = {v: k for k, v in ABS_MOVES.items()}
    parts = mod.split(".")
    for k in range(len(parts), 0, -1):
        head = ".".join(parts[:k])
        if head in inverse:
            return ".".join([inverse[head]] + parts[k:])
    return mod


def resolve(pkg: str, level: int, module: str | None) -> str:
    base = pkg.split(".")
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def relative(pkg: str, target: str) -> tuple[int, str]:
    """(level, module) that names `target` from inside package `pkg`."""
    a, b = pkg.split("."), target.split(".")
    common = 0
    while common < min(len(a), len(b)) and a[common] == b[common]:
        common += 1
    return len(a) - common + 1, ".".join(b[common:])


def exists(mod: str) -> bool:
    return mod in EXISTING or not mod.startswith(PKG + ".")


def new_target(src: str, name: str) -> tuple[str, str]:
    """(module, name) of `name` imported from old absolute module src."""
    mod = ABS_NAME_MOVES.get(src, {}).get(name) or map_module(src) or src
    return mod, ABS_RENAMES.get(src, {}).get(name, name)


def rewrite_import(node: ast.ImportFrom, pkg: str | None, old_pkg: str | None, renames: dict):
    """New statements (list of (module, level, [(name, asname)])) for one ImportFrom, or None."""
    if node.level:
        now = resolve(pkg, node.level, node.module)
        if (exists(now) and map_module(now) is None and now not in ABS_NAME_MOVES
                and not any(map_module(f"{now}.{a.name}") for a in node.names)):
            return None  # already the new layout
        src = resolve(old_pkg, node.level, node.module)
    else:
        src = node.module or ""
    groups: dict[str, list] = {}
    changed = False
    for a in node.names:
        full = f"{src}.{a.name}"
        if full in ABS_MOVES:  # `from package import module`
            new = map_module(full)
            parent, leaf = new.rsplit(".", 1)
            bound = a.asname or a.name
            if leaf != a.name and a.asname is None:
                renames[a.name] = leaf
                bound = leaf
            groups.setdefault(parent, []).append((leaf, None if bound == leaf else bound))
            changed = True
            continue
        mod, name = new_target(src, a.name)
        if name != a.name and a.asname is None:
            renames[a.name] = name
        if mod != src or name != a.name:
            changed = True
        groups.setdefault(mod, []).append((name, a.asname))
    if not changed and not node.level:
        return None
    # Unchanged names of a relative import from a file that moved: written at the new depth.
    out = []
    for mod, names in groups.items():
        if node.level:
            level, rel = relative(pkg, mod)
            out.append((rel, level, names))
        else:
            out.append((mod, 0, names))
    return out


def format_import(indent: str, mod: str, level: int, names, tail: str) -> str:
    items = [n if a is None else f"{n} as {a}" for n, a in names]
    head = f"{indent}from {'.' * level}{mod} import "
    line = head + ", ".join(items) + tail
    if len(line) <= 120:
        return line
    body = "".join(f"{indent}    {i},\n" for i in items)
    return f"{head}({tail}\n{body}{indent})"


def rename_names(text: str, renames: dict) -> str:
    """Rename NAME tokens (never strings or comments)."""
    if not renames:
        return text
    lines = text.splitlines(keepends=True)
    edits = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.NAME and tok.string in renames:
            edits.append((tok.start, tok.end, renames[tok.string]))
    for (r, c0), (_, c1), new in reversed(edits):
        ln = lines[r - 1]
        lines[r - 1] = ln[:c0] + new + ln[c1:]
    return "".join(lines)


DOTTED = re.compile(r"(?<!\w)((?:%s|operators)(?:\.\w+)+)" % PKG)
PATH = re.compile(r"(?<![\w])((?:%s|operators)(?:/\w+)+)(\.py|/|\.(?=[A-Za-z_]))" % PKG)


def rewrite_dotted(m: re.Match) -> str:
    s = m.group(1)
    parts = s.split(".")
    for k in range(len(parts), 0, -1):
        head = ".".join(parts[:k])
        if head in ABS_MOVES:
            rest = parts[k:]
            mod = ABS_MOVES[head]
            if rest and rest[0] in ABS_NAME_MOVES.get(head, {}):
                mod = ABS_NAME_MOVES[head][rest[0]]
            if rest and rest[0] in ABS_RENAMES.get(head, {}):
                rest = [ABS_RENAMES[head][rest[0]]] + rest[1:]
            return ".".join([mod] + rest)
    return s


def rewrite_path(m: re.Match) -> str:
    s, end = m.group(1), m.group(2)
    dotted = s.replace("/", ".")
    # Only a moved module itself or a path inside a moved package: surfacenet_addon/weights/
    # (the shipped weights' folder beside the old weights.py) stays where it is.
    inside = any(dotted.startswith(p + ".") or dotted == p for p in PACKAGES)
    if not inside and (dotted not in ABS_MOVES or end == "/"):
        return m.group(0)
    return map_module(dotted).replace(".", "/") + end


#: Bare mentions (comments, docstrings, docs) of the modules whose name changed.
BARE_PY = {"thinning": "ray_pooling.py", "view_pairs": "geometric.py", "view_embedding": "embedding.py",
           "pair_weighting": "weighting.py"}
BARE = re.compile(r"(?<![\w./])(%s)\.(\w+)" % "|".join(BARE_PY))


def defined_names(mod: str) -> set[str]:
    """Top-level names of a module of the new layout (empty when it is not there)."""
    path = os.path.join(ROOT, *mod.split(".")) + ".py"
    if not os.path.isfile(path):
        return set()
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read())
    out = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if isinstance(t, ast.Name):
                    out.add(t.id)
    return out


def rewrite_bare(m: re.Match) -> str:
    old, rest = m.group(1), m.group(2)
    if rest == "py":
        return BARE_PY[old]
    src = absolute(old)
    mod, name = new_target(src, rest)
    if name not in defined_names(mod):
        return m.group(0)  # view_pairs.pt, or a name the module does not hold
    return f"{mod.rsplit('.', 1)[1]}.{name}"


def rewrite_python(path: str, text: str) -> str:
    mod = module_of(path) or ""
    pkg = package_of(mod, path) if "." in mod or path.endswith("__init__.py") else ""
    old_pkg = package_of(old_module_of(mod), path) if pkg else ""
    tree = ast.parse(text)
    lines = text.splitlines(keepends=True)
    renames: dict = {}
    edits = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom):
            continue
        new = rewrite_import(node, pkg, old_pkg, renames)
        if new is None:
            continue
        first, last = lines[node.lineno - 1], lines[node.end_lineno - 1]
        indent = first[: node.col_offset]
        tail = last[node.end_col_offset:].rstrip("\n")
        stmts = [format_import(indent, m, lv, names, tail if i == 0 else "") for i, (m, lv, names) in enumerate(new)]
        edits.append((node.lineno, node.end_lineno, "\n".join(stmts) + "\n"))
    for a, b, new in sorted(edits, reverse=True):
        lines[a - 1: b] = [new]
    text = "".join(lines)
    # A renamed function is renamed where it is defined too.
    for src, names in ABS_RENAMES.items():
        if mod == map_module(src):
            renames.update(names)
    text = rename_names(text, renames)
    text = DOTTED.sub(rewrite_dotted, text)
    return BARE.sub(rewrite_bare, PATH.sub(rewrite_path, text))


def rewrite_text(text: str) -> str:
    return BARE.sub(rewrite_bare, PATH.sub(rewrite_path, DOTTED.sub(rewrite_dotted, text)))


def move() -> None:
    for old, new in FILE_MOVES.items():
        if os.path.exists(os.path.join(ROOT, old)) and not os.path.exists(os.path.join(ROOT, new)):
            os.makedirs(os.path.dirname(os.path.join(ROOT, new)), exist_ok=True)
            subprocess.run(["git", "mv", old, new], cwd=ROOT, check=True)
    for d in ("geometry", "io", "network", "view_selection", "extraction"):
        init = os.path.join(ROOT, PKG, d, "__init__.py")
        if not os.path.exists(init):
            print(f"relayout: write {os.path.relpath(init, ROOT)} (a docstring only)")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--move"]:
        move()
        return 0
    for path in argv:
        if os.path.abspath(path) == os.path.abspath(__file__):
            continue  # its own tables name the old modules
        with open(path, encoding="utf-8") as f:
            text = f.read()
        new = rewrite_python(path, text) if path.endswith(".py") else rewrite_text(text)
        if new != text:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
            print(f"relayout: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
