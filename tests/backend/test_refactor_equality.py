"""The same points for the same inputs across restructurings of the code (issue 20).

`tests/data/refactor_reference.npz` was recorded by this file's `--record` with the code of
commit 2574289 (before the package was split into stage folders), and recorded again on
2026-12-18 when the shipped weights changed (fine-tuned, l5 distilled), after the code of that
day had given the first recording with the weights before: a small generated scene
reconstructed by the CLI with the shipped weights in fp32 on one thread, (a) with the
defaults of 2026-12-17 (visibility pass with N_v 5 in both runs, sub-voxel points, mesh; τ
0.7, γ 0.8 and the first run's pairs now given on the command line), (b) one run on 3 pairs
at τ 0.6 (γ 0.8), and
(c) (a)'s cache re-thresholded by `merge` (τ 0.5, γ 0.6, adaptive β). A refactor must give
these outputs again. fp32 kernels differ in their last bits between CPU kinds, so a point
may move by float noise or a voxel on a threshold may flip; the test allows that and no
more.

    .venv-backend/bin/python tests/backend/test_refactor_equality.py --record   # rewrite
"""
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REFERENCE = os.path.join(ROOT, "tests", "data", "refactor_reference.npz")

CASES = {
    # the defaults of then; τ, γ, the first run's pairs and the verification stage have changed
    # since, so they are written out
    "default": ["reconstruct", "{scene}", "--tau", "0.7", "--gamma", "0.8", "--first-pass-nv", "5", "--no-verify",
                "--out", "{out}/default.ply", "--mesh", "{out}/default_mesh.ply"],
    "one_run": ["reconstruct", "{scene}", "--no-visibility-pass", "--nv", "3", "--tau", "0.6", "--gamma", "0.8", "--no-verify",
                "--out", "{out}/one_run.ply"],
    "merge": ["merge", "{out}/default.npz", "--tau", "0.5", "--gamma", "0.6", "--adaptive",
              "--out", "{out}/merge.ply"],
}
COMMON = ["--precision", "fp32", "--threads", "1", "--quiet"]


def run_cases(tmp: str) -> dict:
    """Render the scene, run the three cases, return their points, colours and mesh."""
    sys.path.insert(0, ROOT)
    from surfacenet_addon.io.ply import read_ply
    env = dict(os.environ, PYTHONPATH=ROOT)
    scene = os.path.join(tmp, "scene")
    subprocess.run([sys.executable, "-c", "import sys; from surfacenet_addon.training.synthetic_scene import write_scene; "
                    "write_scene(sys.argv[1], n_views=8, size=(96, 72), voxel_size=0.08)", scene],
                   check=True, env=env, cwd=ROOT)
    out = os.path.join(tmp, "out")
    os.makedirs(out, exist_ok=True)
    arrays = {}
    for name, args in CASES.items():
        args = [a.format(scene=os.path.join(scene, "job.json"), out=out) for a in args]
        extra = COMMON if args[0] == "reconstruct" else []
        subprocess.run([sys.executable, "-m", "surfacenet_addon", *args, *extra], check=True, env=env, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        pts, cols, _ = read_ply(os.path.join(out, f"{name}.ply"))
        order = np.lexsort(pts.T[::-1])
        arrays[f"{name}_points"] = pts[order].astype(np.float32)
        arrays[f"{name}_colors"] = cols[order].astype(np.uint8)
    verts = read_ply(os.path.join(out, "default_mesh.ply"))[0]
    arrays["default_mesh_vertices"] = verts[np.lexsort(verts.T[::-1])].astype(np.float32)
    return arrays


def _close_sets(a: np.ndarray, b: np.ndarray, tol: float) -> float:
    """Share of a's points with no point of b within tol (world units)."""
    if len(a) == 0:
        return 0.0
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1) if len(b) else np.full(len(a), np.inf)
    return float((d > tol).mean())


def test_reconstructions_match_the_recorded_ones(tmp_path):
    ref = np.load(REFERENCE)
    got = run_cases(str(tmp_path))
    for name in CASES:
        a, b = got[f"{name}_points"], ref[f"{name}_points"]
        assert len(b) > 100, f"{name}: the reference should hold a real surface"
        # A voxel on the threshold may flip on another CPU: at most 1 % of the points, and
        # every other point where it was (float noise, far below the 0.08 voxel).
        assert abs(len(a) - len(b)) <= max(2, 0.01 * len(b)), f"{name}: {len(a)} points, reference {len(b)}"
        assert _close_sets(a, b, 1e-3) <= 0.01, f"{name}: points moved"
        assert _close_sets(b, a, 1e-3) <= 0.01, f"{name}: reference points missing"
        if len(a) == len(b) and np.allclose(a, b, atol=1e-4):
            assert np.abs(got[f"{name}_colors"].astype(int) - ref[f"{name}_colors"]).max() <= 1, f"{name}: colours"
    # The mesh is the same surface: its vertices where they were, within the flips above.
    a, b = got["default_mesh_vertices"], ref["default_mesh_vertices"]
    assert len(b) > 100 and abs(len(a) - len(b)) <= max(4, 0.02 * len(b))
    assert _close_sets(a, b, 1e-3) <= 0.02 and _close_sets(b, a, 1e-3) <= 0.02, "mesh vertices moved"


if __name__ == "__main__":
    import tempfile
    if "--record" not in sys.argv:
        sys.exit("usage: test_refactor_equality.py --record  (rewrites tests/data/refactor_reference.npz)")
    with tempfile.TemporaryDirectory() as tmp:
        arrays = run_cases(tmp)
    os.makedirs(os.path.dirname(REFERENCE), exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print({k: v.shape for k, v in arrays.items()})
