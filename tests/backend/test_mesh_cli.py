"""The command line's --mesh: `merge --mesh` writes the cache's mesh, refused on a shared path
(`reconstruct --mesh` on a COLMAP model: test_colmap.py)."""
import numpy as np

from surfacenet_addon.job import Params
from surfacenet_addon.io.ply import read_ply
from surfacenet_addon.extraction.surface_mesh import surface_mesh
from test_surface_mesh import _sphere_cache


def test_merge_writes_the_mesh_and_refuses_a_shared_path(tmp_path, capsys):
    from surfacenet_addon import cli
    from surfacenet_addon.io.result_cache import save_cache

    part = str(tmp_path / "part.npz")
    save_cache(_sphere_cache(), part)
    (tmp_path / "out").mkdir()
    out, mesh = tmp_path / "out" / "points.ply", tmp_path / "out" / "mesh.ply"
    assert cli.main(["merge", part, "--out", str(out), "--mesh", str(mesh), "--gamma", "0"]) == 0
    verts, cols, _ = read_ply(str(mesh))
    want = surface_mesh(_sphere_cache(), Params(gamma=0.0, nv=1))  # merge's default τ
    assert np.allclose(verts, want.vertices, atol=1e-5) and np.array_equal(cols, want.colors)
    assert "triangles" in capsys.readouterr().err
    assert cli.main(["merge", part, "--out", str(out), "--mesh", str(out), "--gamma", "0"]) == 2
    assert "--mesh is the same file" in capsys.readouterr().err
