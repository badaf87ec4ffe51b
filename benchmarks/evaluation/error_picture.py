"""One picture per scored scene, so a person can see where a figure comes from: the
reconstruction's points seen from one of the scene's cameras, coloured by their distance to
the true surface (precision), beside the reference surface from the same camera, coloured by
whether a point came within the tolerance of it (recall). numpy and OpenCV only.
"""
from __future__ import annotations

import numpy as np

#: Distance bands (voxels) and their BGR colours for the left half: what precision counts.
BANDS = ((0.5, (60, 180, 60)), (1.0, (80, 220, 200)), (2.0, (40, 140, 255)), (np.inf, (40, 40, 230)))
FOUND, MISSED = (200, 150, 40), (180, 60, 200)  # BGR: reference points reached / not reached


def band_colours(dist_vox: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 BGR colour of each distance (voxels) by BANDS."""
    out = np.empty((len(dist_vox), 3), np.uint8)
    lo = -np.inf
    for hi, colour in BANDS:
        out[(dist_vox > lo) & (dist_vox <= hi)] = colour
        lo = hi
    return out


def splat(points: np.ndarray, colours: np.ndarray, camera, radius: int = 1, background=(30, 30, 30)) -> np.ndarray:
    """(H, W, 3) uint8: the points drawn as squares of 2·radius+1 pixels in the camera's
    photo frame, nearest last (a painter's z-order), over a flat background."""
    img = np.empty((camera.height, camera.width, 3), np.uint8)
    img[:] = background
    if len(points) == 0:
        return img
    uv, depth = camera.project(np.asarray(points, np.float64))
    ok = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    order = np.flatnonzero(ok)[np.argsort(-depth[ok])]
    u, v = uv[order, 0].astype(int), uv[order, 1].astype(int)
    for du in range(-radius, radius + 1):
        for dv in range(-radius, radius + 1):
            uu = np.clip(u + du, 0, camera.width - 1)
            vv = np.clip(v + dv, 0, camera.height - 1)
            img[vv, uu] = colours[order]  # later (nearer) writes win
    return img


def error_picture(points: np.ndarray, surface: np.ndarray, reference: np.ndarray, voxel: float, camera,
                  tol_vox: float = 1.0, title: str = "") -> np.ndarray:
    """(H, 2W, 3) uint8 BGR: left, the points coloured by their distance to the surface
    (BANDS); right, the reference points, FOUND within tol_vox voxels of a point or MISSED;
    a caption under each half."""
    import cv2
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points):
        dist = cKDTree(surface).query(points, k=1)[0] / voxel
        found = cKDTree(points).query(reference, k=1, distance_upper_bound=tol_vox * voxel)[0] < tol_vox * voxel
    else:
        dist, found = np.zeros(0), np.zeros(len(reference), bool)
    radius = max(1, round(camera.width / 640))
    left = splat(points, band_colours(dist), camera, radius)
    right = splat(reference, np.where(found[:, None], FOUND, MISSED).astype(np.uint8), camera, radius)
    precision = float((dist <= tol_vox).mean()) if len(dist) else float("nan")
    recall = float(found.mean()) if len(found) else float("nan")
    scale = camera.width / 640

    def caption(img, top, bottom):
        for text, y in ((top, int(20 * scale)), (bottom, img.shape[0] - int(10 * scale))):
            cv2.putText(img, text, (int(8 * scale), y), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, (255, 255, 255),
                        max(1, round(scale)), cv2.LINE_AA)

    caption(left, f"{title}: points, precision@{tol_vox:g} {precision:.3f}",
            "off the surface: green <0.5, yellow <1, orange <2, red >2 voxels")
    caption(right, f"reference, recall@{tol_vox:g} {recall:.3f}", "blue: found, magenta: missed")
    return np.concatenate([left, right], axis=1)


def picture_camera(cameras):
    """The camera a scene's picture is drawn from: the middle one of the job's list."""
    return cameras[len(cameras) // 2]
