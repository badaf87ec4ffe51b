"""What the validation suite holds: its scene kinds, their seeds and the dev / test split.

Pure Python (no bpy, no numpy), shared by benchmarks/suite_render.py (Blender) and
benchmarks/suite_score.py (the backend), so both agree on every scene's name, kind, split
and random stream.

Every kind has `per_kind` variants (default PER_KIND = 4, two per kind in each half: with one
scene per kind and half the halves were 0.16 F apart); variant v goes to the dev half when v
is even and to the test half when it is odd, so each kind is in both halves and the halves
never share a scene. Scene (kind, v) draws everything from numpy's
default_rng([SUITE_SEED, kind number, v]): a three-number seed, which a two-number training
seed ([seed, i]) never equals, and the kinds themselves are built only here (the training
generator has its own families).
"""
from __future__ import annotations

#: The suite's seed; change it and every scene changes (and the figures with it).
SUITE_SEED = 160_017
#: Scene kinds, in the order they are numbered (the number is part of each scene's seed).
KINDS = ("floating", "facade", "tabletop", "low_texture", "clutter", "sparse", "studio")
SPLITS = ("dev", "test")
#: Variants per kind by default (28 scenes; the first fourteen are those of per_kind 2).
PER_KIND = 4
#: What each kind stands for (the docs' table uses these words).
DESCRIPTIONS = {
    "floating": "one smooth, softly textured object floating in the air, rings of views at constant elevation",
    "facade": "a relief wall, steps and a column with photo textures, views from the front only",
    "tabletop": "a photo-textured still life with thin parts (pencils, a rod, a mug handle), DTU-like arcs",
    "low_texture": "smooth objects of nearly uniform colour, some glossy, on a faint ground, a hemisphere",
    "clutter": "many small objects packed together behind posts and low walls, a hemisphere",
    "sparse": "three objects seen by a sparse rig of 8-12 views",
    "studio": "one object on a dark backdrop in a loose volume (free space on every side), turntable rings",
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


def suite_scenes(per_kind: int = PER_KIND, split: str = "all", kinds=KINDS) -> list[dict]:
    """The suite's scenes as dicts {name, kind, kind_id, variant, split, seed}, kind by kind.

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
                            "seed": [SUITE_SEED, k, v]})
    return out
