"""The verification stage's parameters, in one frozen dataclass.

Lengths are in voxels of the run's grid, so one set of defaults serves every scene scale.
The defaults are those of the probe that measured the stage (F +0.06 to +0.21 on every scene
at 640×480, 24–50 views, voxels of 2–4 px), but for a coarser search over fewer source views
(steps of 0.4 voxel, 6 views, the best 4): on the suite's dev half it gives the same F as 0.2,
8 and 5 for about a fifth of the stage's time (docs/MODEL_CARD.md, "Verification").
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class VerificationSettings:
    """Parameters of verify_points (lengths in voxels, angles in degrees)."""

    patch_size: int = 7
    """Edge of the square patch, in reference-view pixels (odd)."""
    search_vox: float = 4.0
    """Half-range of the depth search along the reference ray."""
    step_vox: float = 0.4
    """Step of the depth search; a parabola through the peak and its neighbours refines it."""
    ncc_min: float = 0.8
    """Peak aggregated NCC a point needs before it is moved."""
    texture_min: float = 0.01
    """Grey standard deviation (full scale 1) of the reference patch a point needs before it
    is moved: NCC on a flat patch is noise."""
    top_k: int = 4
    """The aggregated NCC is the mean of this many best source views."""
    max_source_views: int = 6
    """Source views scored per point (the most head-on of those in the angle range)."""
    min_source_views: int = 2
    """Fewer scorable source views than this: score −1, the point stays where it is."""
    angle_min_deg: float = 3.0
    """Smallest angle between the reference and a source ray at the point (parallax)."""
    angle_max_deg: float = 75.0
    """Largest such angle (beyond it the two views rarely see the same patch alike)."""
    zbuffer_scale: float = 0.25
    """Resolution of the occlusion z-buffer relative to the photo: coarse enough that the
    points (a voxel apart) leave no holes in it."""
    occlusion_tol_vox: float = 8.0
    """A point is occluded in a view when it lies more than this behind the z-buffer's
    nearest point: the network's shell is several voxels thick."""
    facing_margin: float = 0.05
    """A view faces a point when cos(normal, direction to the camera) exceeds this."""
    normal_radius_vox: int = 2
    """Neighbourhood radius of the PCA normals, in voxels."""
    chunk_size: int = 512
    """Points processed at once; memory grows linearly with it."""

    def validate(self) -> None:
        """Raise InputError for parameters the stage cannot use."""
        if self.patch_size < 3 or self.patch_size % 2 == 0:
            raise InputError(f"patch_size must be odd and at least 3, got {self.patch_size}")
        if not 0 < self.step_vox <= self.search_vox:
            raise InputError(f"step_vox must lie in (0, search_vox], got {self.step_vox}")
        if not -1.0 <= self.ncc_min <= 1.0:
            raise InputError(f"ncc_min must lie in [-1, 1], got {self.ncc_min}")
        if self.texture_min < 0:
            raise InputError(f"texture_min must be non-negative, got {self.texture_min}")
        if not 1 <= self.min_source_views <= self.max_source_views or self.top_k < 1:
            raise InputError("need 1 ≤ min_source_views ≤ max_source_views and top_k ≥ 1, got "
                             f"{self.min_source_views}, {self.max_source_views}, {self.top_k}")
        if not 0 <= self.angle_min_deg < self.angle_max_deg <= 180:
            raise InputError(f"need 0 ≤ angle_min_deg < angle_max_deg ≤ 180, got "
                             f"{self.angle_min_deg}, {self.angle_max_deg}")
        if not 0 < self.zbuffer_scale <= 1 or self.occlusion_tol_vox <= 0:
            raise InputError("zbuffer_scale must lie in (0, 1] and occlusion_tol_vox be positive")
        if self.normal_radius_vox < 1 or self.chunk_size < 1:
            raise InputError("normal_radius_vox and chunk_size must be at least 1")
