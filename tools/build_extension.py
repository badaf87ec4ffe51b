"""Build the extension zip (`make extension`): validate blender_manifest.toml with Blender's
own tool, then `blender_ext.py build` into build/.

    .venv/bin/python tools/build_extension.py --out build

blender_ext.py ships with Blender (and the bpy wheel) under
scripts/addons_core/bl_pkg/cli/. It honours the manifest's [build] paths_exclude_pattern.
Prints the zip's path on stdout.
"""
from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Paths the package must hold, and prefixes it must not.
REQUIRED = ("blender_manifest.toml", "__init__.py", "operators/__init__.py", "panels/__init__.py",
            "surfacenet_addon/__init__.py", "surfacenet_addon/worker.py", "surfacenet_addon/worker_client.py",
            *(f"surfacenet_addon/{d}/__init__.py" for d in ("geometry", "io", "io/datasets", "network",
                                                            "view_selection", "extraction", "training")))
FORBIDDEN = (".venv/", ".venv-backend/", "tests/", "docs/", ".git/", "build/", "demo_out/", "runs/")


def find_blender_ext() -> str:
    """Path of blender_ext.py: $BLENDER_EXT, else next to the bpy module, else Blender's."""
    env = os.environ.get("BLENDER_EXT")
    if env and os.path.isfile(env):
        return env
    rel = os.path.join("scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
    try:
        import importlib.util

        spec = importlib.util.find_spec("bpy")
        if spec is not None and spec.submodule_search_locations:
            for base in spec.submodule_search_locations:
                hits = sorted(glob.glob(os.path.join(base, "*", rel)))
                if hits:
                    return hits[-1]
    except (ImportError, ValueError):
        pass
    for pattern in ("/usr/share/blender/*/" + rel, "/opt/blender*/*/" + rel):
        hits = sorted(glob.glob(pattern))
        if hits:
            return hits[-1]
    raise SystemExit("build_extension: cannot find Blender's blender_ext.py; set BLENDER_EXT to its path")


def manifest_id_version(root: str = ROOT) -> tuple[str, str]:
    import tomllib

    with open(os.path.join(root, "blender_manifest.toml"), "rb") as f:
        m = tomllib.load(f)
    return m["id"], m["version"]


def validate(tool: str, path: str) -> None:
    """Blender's validator on a source folder or a built zip; SystemExit with its message."""
    p = subprocess.run([sys.executable, tool, "validate", path], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"build_extension: {path} does not validate:\n{p.stdout}{p.stderr}")


def check_zip(path: str) -> list[str]:
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    missing = [r for r in REQUIRED if r not in names]
    leaked = sorted({n.split("/")[0] + "/" for n in names if n.startswith(FORBIDDEN)})
    if missing or leaked:
        raise SystemExit(f"build_extension: {path} lacks {missing} or holds {leaked}")
    return names


def build(out_dir: str, root: str = ROOT) -> str:
    tool = find_blender_ext()
    validate(tool, root)
    ext_id, version = manifest_id_version(root)
    os.makedirs(out_dir, exist_ok=True)
    zip_path = os.path.join(os.path.abspath(out_dir), f"{ext_id}-{version}.zip")
    if os.path.exists(zip_path):
        os.remove(zip_path)
    p = subprocess.run([sys.executable, tool, "build", "--source-dir", root, "--output-filepath", zip_path],
                       capture_output=True, text=True)
    if p.returncode != 0 or not os.path.isfile(zip_path):
        raise SystemExit(f"build_extension: blender_ext.py build failed:\n{p.stdout}{p.stderr}")
    validate(tool, zip_path)
    names = check_zip(zip_path)
    if not any(n.startswith("surfacenet_addon/weights/") and n.endswith(".pt") for n in names):
        sys.stderr.write("build_extension: note: no trained weights in surfacenet_addon/weights/; "
                         "users must choose a weights file in the preferences\n")
    return zip_path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Build the SurfaceNet extension zip.")
    p.add_argument("--out", default=os.path.join(ROOT, "build"), help="output folder (default build/)")
    args = p.parse_args(argv)
    path = build(args.out)
    size = os.path.getsize(path)
    sys.stderr.write(f"build_extension: {path} ({size / 2**20:.1f} MiB)\n")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
