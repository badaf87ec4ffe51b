"""The network's frame follows the scene's up: the signed axis permutations, the choice from
the cameras, and a reconstruction of a scene whose up is not the grid's z."""
import numpy as np
import pytest
import torch

from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.errors import InputError
from surfacenet_addon.network.network_frame import (
    UP_CHOICES,
    InFrame,
    axis_vector,
    choose_frame,
    frame_for_up,
    turn_world,
)
from surfacenet_addon.pipeline import reconstruct
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig

from e2e_fixtures import tiny_scene


@pytest.mark.parametrize("up", UP_CHOICES)
def test_each_frame_is_a_rotation_that_takes_up_to_the_networks_z(up):
    f = frame_for_up(axis_vector(up))
    M = f.matrix()
    assert np.allclose(M @ M.T, np.eye(3)) and np.isclose(np.linalg.det(M), 1.0)
    assert np.allclose(M @ axis_vector(up), [0, 0, 1]) and f.up == up
    x = torch.randn(2, 3, 4, 5, 6)
    assert torch.equal(f.from_network(f.to_network(x)), x)
    # a voxel at grid index g lands at network index M (g − centre) + centre
    cube = torch.zeros(1, 1, 4, 4, 4)
    cube[0, 0, 0, 1, 3] = 1
    got = (f.to_network(cube)[0, 0] == 1).nonzero()[0].numpy()
    assert np.allclose(got, M @ (np.array([0, 1, 3]) - 1.5) + 1.5)


def test_the_network_in_a_turned_frame_sees_the_turned_cube_as_the_original():
    torch.manual_seed(0)
    net = SurfaceNet(SurfaceNetConfig(width=0.25)).eval()
    f = frame_for_up(axis_vector("-x"))
    x = torch.randn(2, 6, 16, 16, 16)
    turned = f.from_network(x)  # the same cubes, in a world whose up is −x
    with torch.no_grad():
        assert torch.allclose(InFrame(net, f)(turned), f.from_network(net(x)), atol=1e-5)


def look_at(eye, up):
    """World-to-camera R, t of a camera at eye looking at the origin, image −y along up."""
    f = -eye / np.linalg.norm(eye)
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(f, right), f])
    return R, -R @ eye


def rig(up=(0.0, 0.0, 1.0), n=8, elevation=30.0, roll_every=None):
    """n cameras on a ring looking at the origin, upright with respect to `up`."""
    up = np.asarray(up, float)
    a = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    cams = []
    for i in range(n):
        th, el = 2 * np.pi * i / n, np.radians(elevation)
        eye = 3 * (np.cos(el) * (np.cos(th) * e1 + np.sin(th) * e2) + np.sin(el) * up)
        R, t = look_at(eye, up)
        if roll_every and i % roll_every == 0:
            R = np.diag([-1.0, -1.0, 1.0]) @ R  # the image upside down
            t = np.diag([-1.0, -1.0, 1.0]) @ t
        cams.append(Camera(f"c{i}", np.array([[50.0, 0, 32], [0, 50.0, 32], [0, 0, 1]]), R, t, 64, 64))
    return cams


def test_the_frame_follows_the_cameras_up():
    assert choose_frame(rig((0, 0, 1))).identity  # a Blender scene: nothing changes
    assert choose_frame(rig((-1, 0, 0))).up == "-x"  # the Middlebury temple's up
    assert choose_frame(rig((0.2, -0.3, -0.93))).up == "-z"  # tilted, nearest axis
    assert choose_frame(rig((0, 0, 1)), "+y").up == "+y"  # asked for


def test_cameras_that_disagree_or_look_straight_down_keep_the_grids_z():
    assert choose_frame(rig((-1, 0, 0), roll_every=2)).identity  # half of them upside down
    # looking straight down at a z-up world, every image's top towards +y ("north")
    down = rig((0, 1, 0), elevation=0.0, n=1)[0]
    R = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # camera z = world −z, image −y = world +y
    nadir = [Camera(f"n{i}", down.K, R, -R @ np.array([0.1 * i, 0, 3.0]), 64, 64) for i in range(6)]
    assert np.allclose(-nadir[0].R[1], [0, 1, 0])
    assert choose_frame(nadir).identity


def test_an_unknown_up_is_refused_with_its_name(tmp_path):
    job = tiny_scene(tmp_path)
    job.up = "up"
    with pytest.raises(InputError, match="up must be auto or one of"):
        reconstruct(job.with_config(threads=1))


def test_a_scene_whose_up_is_another_axis_gives_the_upright_scenes_surface(tmp_path):
    """The tiny scene, and the same scene in a world turned so that its up is −x (or −z): with
    the frame chosen from the cameras the network sees the turned cubes exactly as the
    upright ones, so the points are the upright points turned. The box is two cube cores
    wide on every axis, so that the tiling maps onto itself when an axis flips."""
    from scipy.spatial import cKDTree

    job = tiny_scene(tmp_path)
    centre, half = (job.bbox[:3] + job.bbox[3:]) / 2, 26 * job.voxel_size
    job.bbox = np.concatenate([centre - half, centre + half])
    upright = reconstruct(job.with_config(threads=1, precision="fp32", verify=False))
    assert upright.report["network_up"] == "+z" and len(upright.surface.points) > 200
    for up in ("-x", "-z"):
        turned, Q = turn_world(job, up)
        rec = reconstruct(turned.with_config(threads=1, precision="fp32", verify=False))
        assert rec.report["network_up"] == up
        dist, _ = cKDTree(rec.surface.points).query(upright.surface.points @ Q.T)
        # the same points; sub-voxel offsets, summed in another order and kept as float16,
        # may differ in their last bits
        assert (dist < 1e-4 * job.voxel_size).mean() > 0.99
        assert abs(len(rec.surface.points) - len(upright.surface.points)) <= 0.01 * len(upright.surface.points)
        # the network left in the grid's frame sees the turned scene on its side: another surface
        turned.up = "+z"
        side = reconstruct(turned.with_config(threads=1, precision="fp32", verify=False))
        dist, _ = cKDTree(side.surface.points).query(upright.surface.points @ Q.T)
        assert (dist < 1e-6 * job.voxel_size).mean() < 0.9


def test_the_job_file_carries_the_up(tmp_path):
    from surfacenet_addon.job import load_job

    job = tiny_scene(tmp_path)
    assert job.up == "auto"
    job.up = "-x"
    job.save(str(tmp_path / "job.json"))
    assert load_job(str(tmp_path / "job.json")).up == "-x"
