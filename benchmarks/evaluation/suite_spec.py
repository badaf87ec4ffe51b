"""What the validation suite holds: its scene kinds, their seeds, sizes and the dev / test split.

Pure Python (no bpy, no numpy), shared by benchmarks/suite_render.py (Blender) and
benchmarks/suite_score.py (the backend), so both agree on every scene's name, kind, split,
size and random stream.

The scenes are at the scale users bring: photos 640×480 (HIRES scenes 1280×960, so the
shrink to the trained footprint is measured too), 24–50 views on the rigs users shoot
(the sparse kind excepted: its point is a sparse rig), volumes whose longest side has
GRID_RANGE voxels, each voxel spanning FOOTPRINT_PX pixels at 640×480.

Every kind has `per_kind` variants (default PER_KIND = 6, three per kind in each half: with
one scene per kind and half the halves differed by 0.06 mean F and one kind's two scenes by
0.20); variant v goes to the dev half when v is even and to the test half when it is odd, so
each kind is in both halves and the halves never share a scene. Scene (kind, v) draws
everything from numpy's default_rng([SUITE_SEED, kind number, v]): a three-number seed,
which a two-number training seed ([seed, i]) never equals, and the kinds themselves are
built only here (the training generator has its own families).
"""
from __future__ import annotations

#: The suite's seed; change it and every scene changes (and the figures with it).
SUITE_SEED = 340_640
#: Scene kinds, in the order they are numbered (the number is part of each scene's seed).
KINDS = ("floating", "facade", "tabletop", "low_texture", "clutter", "sparse", "studio",
         "indoor", "turntable", "shiny")
SPLITS = ("dev", "test")
#: Variants per kind by default (60 scenes, 30 a half).
PER_KIND = 6
#: Voxels along the volume's longest side, drawn per scene in [lo, hi].
GRID_RANGE = (96, 160)
#: A voxel's footprint in pixels at the volume's centre in a 640×480 photo, drawn per scene
#: (the lens is chosen from it, unless the meshes would not fit the frame).
FOOTPRINT_PX = (2.0, 4.0)
#: The photos' size, and that of the HIRES scenes (twice as wide: a footprint of 4–8 px that
#: the product shrinks to its trained range).
IMAGE_SIZE = (640, 480)
HIRES_SIZE = (1280, 960)
#: (kind, variant) of the scenes rendered at HIRES_SIZE: two per half, of kinds that render fast.
HIRES = frozenset({("tabletop", 0), ("studio", 2), ("tabletop", 1), ("studio", 3)})
#: Views per scene, drawn per kind in [lo, hi].
VIEWS = {"floating": (24, 36), "facade": (24, 36), "tabletop": (32, 49), "low_texture": (24, 40),
         "clutter": (30, 50), "sparse": (10, 16), "studio": (24, 40), "indoor": (28, 40),
         "turntable": (24, 36), "shiny": (30, 45)}
#: What each kind stands for (the docs' table uses these words).
DESCRIPTIONS = {
    "floating": "one smooth, softly textured object floating in the air against a flat world colour, rings of views",
    "facade": "a relief wall, steps and a column with photo textures, views from the front only",
    "tabletop": "a photo-textured still life with thin parts (pencils, a rod, a mug handle), DTU-like arcs",
    "low_texture": "smooth objects of nearly uniform colour, some glossy, on a faint ground, a hemisphere",
    "clutter": "many small objects packed together behind posts and low walls, a handheld-like path",
    "sparse": "three objects seen by a sparse rig of 10-16 views",
    "studio": "one object on a dark backdrop in a loose volume (free space on every side), turntable rings",
    "indoor": "a room's corner seen from inside: two photo-textured walls, a floor, a table, a box and a shiny ball",
    "turntable": "an object turned on a turntable before a fixed camera and a cluttered room behind it",
    "shiny": "metallic objects among matte, textured ones on a ground, a handheld-like path or a hemisphere",
}
#: Photographs of the scikit-image wheel (skimage/data) the suite textures with; a training
#: generator should take its photos from the others.
PHOTOS = ("brick", "coffee", "chelsea", "rocket")


def split_of(variant: int) -> str:
    """The half a kind's variant belongs to: even → dev, odd → test."""
    if variant < 0:
        raise ValueError(f"variant must be ≥ 0, got {variant}")
    return SPLITS[variant % 2]


def scene_name(kind: str, variant: int) -> str:
    """The scene's folder name, e.g. "facade_test0" for variant 1 of the facades."""
    return f"{kind}_{split_of(variant)}{variant // 2}"


def image_size(kind: str, variant: int) -> tuple[int, int]:
    """(width, height) of the scene's photos."""
    return HIRES_SIZE if (kind, variant) in HIRES else IMAGE_SIZE


def suite_scenes(per_kind: int = PER_KIND, split: str = "all", kinds=KINDS) -> list[dict]:
    """The suite's scenes as dicts {name, kind, kind_id, variant, split, seed, image_size},
    kind by kind.

    split: "dev", "test" or "all"; seed: the list default_rng takes for the scene.
    """
    if split not in SPLITS + ("all",):
        raise ValueError(f"split must be dev, test or all, got {split!r}")
    if per_kind < 1:
        raise ValueError(f"per_kind must be ≥ 1, got {per_kind}")
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown scene kind(s) {', '.join(unknown)}; the kinds are {', '.join(KINDS)}")
    out = []
    for kind in kinds:
        k = KINDS.index(kind)
        for v in range(per_kind):
            s = split_of(v)
            if split in ("all", s):
                out.append({"name": scene_name(kind, v), "kind": kind, "kind_id": k, "variant": v, "split": s,
                            "seed": [SUITE_SEED, k, v], "image_size": list(image_size(kind, v))})
    return out
