"""Random Cycles materials for training scenes: Blender's procedural textures, real
photographs as box-projected image textures, and the hard cases of multi-view stereo (nearly
uniform, glossy and dark surfaces). Needs only bpy and numpy.

The photographs are the ones the scikit-image wheel ships in skimage/data
(requirements-blender.txt installs it in .venv; nothing here imports it, the files are only
located). They are never the evaluation images of ../shared/data.
"""
from __future__ import annotations

import importlib.util
import os

import bpy
import numpy as np

#: Photographs of skimage/data used as textures: colour photos and grey ones (tinted).
#: brick, coffee, chelsea and rocket are left to the validation suite (benchmarks/), so its
#: photo textures are never seen in training.
PHOTOS = ("grass.png", "gravel.png", "astronaut.png", "motorcycle_left.png", "ihc.png", "retina.jpg",
          "hubble_deep_field.jpg", "camera.png", "coins.png", "moon.png", "page.png", "text.png",
          "color.png", "cell.png")

KINDS = ("procedural", "photo", "low_texture", "glossy", "dark", "smooth")
#: How often each kind is drawn by default. `smooth` (glazed or painted: nearly one colour and
#: shiny) came later at 0, which leaves the draws of the datasets made before it unchanged;
#: a dataset asks for it with a mix of its own (material_mix).
KIND_P = (0.38, 0.32, 0.1, 0.12, 0.08, 0.0)


def material_mix(text: str) -> tuple[float, ...]:
    """A mix of material kinds from "kind=weight,…" (kinds left out get 0) → probabilities in
    KINDS order, summing to 1. Raises ValueError naming what is wrong."""
    weights = dict.fromkeys(KINDS, 0.0)
    for part in filter(None, (p.strip() for p in text.split(","))):
        kind, sep, value = part.partition("=")
        kind = kind.strip()
        if not sep or kind not in weights:
            raise ValueError(f"material mix {text!r}: expected kind=weight with kind one of {', '.join(KINDS)}, not {part!r}")
        try:
            w = float(value)
        except ValueError:
            raise ValueError(f"material mix {text!r}: the weight of {kind} is not a number ({value.strip()!r})") from None
        if not w >= 0:
            raise ValueError(f"material mix {text!r}: the weight of {kind} must be ≥ 0")
        weights[kind] = w
    total = sum(weights.values())
    if total <= 0:
        raise ValueError(f"material mix {text!r}: no kind has a positive weight")
    return tuple(w / total for w in weights.values())


def photo_dir() -> str:
    """skimage/data of the installed scikit-image wheel (located, not imported)."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("scikit-image is not installed (requirements-blender.txt): its photographs are the textures")
    return os.path.join(list(spec.submodule_search_locations)[0], "data")


def available_photos() -> list[str]:
    d = photo_dir()
    found = [os.path.join(d, p) for p in PHOTOS if os.path.exists(os.path.join(d, p))]
    if not found:
        raise RuntimeError(f"no photographs found in {d}")
    return found


def _color(rng, dark: bool = False) -> tuple:
    """A random RGBA colour: hue anywhere, saturation and value moderate (or dark)."""
    import colorsys

    h, s = rng.random(), rng.uniform(0.0, 0.9)
    v = rng.uniform(0.02, 0.12) if dark else rng.uniform(0.15, 0.95)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (r, g, b, 1.0)


def _new_material(name: str):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    return mat, nt, bsdf


def _mapped_coords(nt, rng, scale: float):
    """Object coordinates, randomly rotated and scaled (a Mapping node) → its output socket."""
    coord = nt.nodes.new("ShaderNodeTexCoord")
    mapping = nt.nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = (scale, scale, scale)
    mapping.inputs["Rotation"].default_value = tuple(rng.uniform(0, 6.283, 3))
    mapping.inputs["Location"].default_value = tuple(rng.uniform(-5, 5, 3))
    nt.links.new(coord.outputs["Object"], mapping.inputs["Vector"])
    return mapping.outputs["Vector"]


def _ramp(nt, rng, fac_socket, n_colors: int, dark: bool = False, spread: float = 1.0):
    """A colour ramp of n random colours driven by fac_socket → its Color output."""
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    els = ramp.color_ramp.elements
    while len(els) < n_colors:
        els.new(0.5)
    pos = np.sort(rng.uniform(0.0, 1.0, n_colors))
    base = np.array(_color(rng, dark))
    for e, p in zip(els, pos):
        c = np.array(_color(rng, dark))
        e.color = tuple(base + spread * (c - base))
        e.position = float(p)
    ramp.color_ramp.interpolation = "CONSTANT" if rng.random() < 0.25 else "LINEAR"
    nt.links.new(fac_socket, ramp.inputs["Fac"])
    return ramp.outputs["Color"]


def _procedural_factor(nt, rng, vec):
    """One of Blender's procedural textures at a random scale → a scalar output socket."""
    kind = rng.choice(["noise", "voronoi", "wave", "magic", "checker", "brick"])
    if kind == "noise":
        n = nt.nodes.new("ShaderNodeTexNoise")
        n.inputs["Scale"].default_value = rng.uniform(2, 25)
        n.inputs["Detail"].default_value = rng.uniform(1, 12)
        n.inputs["Distortion"].default_value = rng.uniform(0, 2)
        out = n.outputs["Fac"]
    elif kind == "voronoi":
        n = nt.nodes.new("ShaderNodeTexVoronoi")
        n.inputs["Scale"].default_value = rng.uniform(3, 30)
        out = n.outputs["Distance"]
    elif kind == "wave":
        n = nt.nodes.new("ShaderNodeTexWave")
        n.inputs["Scale"].default_value = rng.uniform(1, 10)
        n.inputs["Distortion"].default_value = rng.uniform(0, 15)
        n.inputs["Detail"].default_value = rng.uniform(0, 8)
        out = n.outputs["Fac"]
    elif kind == "magic":
        n = nt.nodes.new("ShaderNodeTexMagic")
        n.inputs["Scale"].default_value = rng.uniform(1, 8)
        n.inputs["Distortion"].default_value = rng.uniform(0.5, 3)
        out = n.outputs["Fac"]
    elif kind == "checker":
        n = nt.nodes.new("ShaderNodeTexChecker")
        n.inputs["Scale"].default_value = rng.uniform(2, 20)
        out = n.outputs["Fac"]
    else:
        n = nt.nodes.new("ShaderNodeTexBrick")
        n.inputs["Scale"].default_value = rng.uniform(2, 10)
        out = n.outputs["Fac"]
    nt.links.new(vec, n.inputs["Vector"])
    return out


def _bump(nt, bsdf, height_socket, strength: float):
    b = nt.nodes.new("ShaderNodeBump")
    b.inputs["Strength"].default_value = strength
    nt.links.new(height_socket, b.inputs["Height"])
    nt.links.new(b.outputs["Normal"], bsdf.inputs["Normal"])


def _photo_color(nt, rng, vec, photos: list[str]):
    """A photograph box-projected on the object, tinted (grey photos get colour) → Color."""
    path = photos[int(rng.integers(len(photos)))]
    img = bpy.data.images.load(path, check_existing=True)
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.projection = "BOX"
    tex.projection_blend = float(rng.uniform(0.1, 0.4))
    tex.extension = "MIRROR"
    nt.links.new(vec, tex.inputs["Vector"])
    tint = nt.nodes.new("ShaderNodeVectorMath")
    tint.operation = "MULTIPLY"
    c = np.array(_color(rng))[:3]
    tint.inputs[1].default_value = tuple(0.45 + 0.55 * c / max(c.max(), 1e-3)) if rng.random() < 0.6 else (1.0, 1.0, 1.0)
    nt.links.new(tex.outputs["Color"], tint.inputs[0])
    return tint.outputs["Vector"], tex.outputs["Color"]


def random_material(rng, name: str, photos: list[str], size: float = 1.0, kind: str | None = None,
                    p: tuple[float, ...] = KIND_P):
    """A new material of a random kind (drawn with probabilities p in KINDS order, or `kind`);
    size: the object's extent (world units), so texture scales are drawn relative to it.
    → (material, kind)."""
    kind = kind or KINDS[int(rng.choice(len(KINDS), p=p))]
    mat, nt, bsdf = _new_material(name)
    bsdf.inputs["Roughness"].default_value = float(rng.uniform(0.4, 1.0))
    bsdf.inputs["Metallic"].default_value = 0.0
    vec = _mapped_coords(nt, rng, float(rng.uniform(0.5, 2.0)) / max(size, 0.05))
    if kind == "photo":
        col, raw = _photo_color(nt, rng, vec, photos)
        nt.links.new(col, bsdf.inputs["Base Color"])
        if rng.random() < 0.4:
            _bump(nt, bsdf, raw, float(rng.uniform(0.05, 0.3)))
    elif kind in ("low_texture", "smooth"):
        # nearly uniform: a faint noise between two close colours; smooth (glazed, painted) is
        # fainter still and shiny, so shading and highlights that move with the view are most
        # of what the views see
        fac = _procedural_factor(nt, rng, vec)
        spread = float(rng.uniform(0.02, 0.12) if kind == "low_texture" else rng.uniform(0.0, 0.06))
        nt.links.new(_ramp(nt, rng, fac, 2, spread=spread), bsdf.inputs["Base Color"])
        if kind == "smooth":
            bsdf.inputs["Roughness"].default_value = float(rng.uniform(0.05, 0.45))
    else:
        fac = _procedural_factor(nt, rng, vec)
        dark = kind == "dark"
        nt.links.new(_ramp(nt, rng, fac, int(rng.integers(2, 5)), dark=dark), bsdf.inputs["Base Color"])
        if rng.random() < 0.4:
            _bump(nt, bsdf, fac, float(rng.uniform(0.05, 0.4)))
        if kind == "glossy":
            bsdf.inputs["Roughness"].default_value = float(rng.uniform(0.03, 0.3))
            bsdf.inputs["Metallic"].default_value = float(rng.choice([0.0, rng.uniform(0.3, 1.0)]))
    return mat, kind


def world_background(rng, scene, busy: bool, photos: list[str]) -> dict:
    """The world: a flat colour, or a busy one (a procedural texture or a photograph over
    the view directions). It lights the scene too. → a description for the scene's meta."""
    world = bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    nt = world.node_tree
    bg = next(n for n in nt.nodes if n.type == "BACKGROUND")
    strength = float(rng.uniform(0.1, 1.0))
    bg.inputs["Strength"].default_value = strength
    if not busy:
        c = _color(rng)
        bg.inputs["Color"].default_value = c
        return {"background": "flat", "world_strength": strength}
    coord = nt.nodes.new("ShaderNodeTexCoord")
    if rng.random() < 0.5:
        env = nt.nodes.new("ShaderNodeTexEnvironment")
        env.image = bpy.data.images.load(photos[int(rng.integers(len(photos)))], check_existing=True)
        nt.links.new(coord.outputs["Generated"], env.inputs["Vector"])
        nt.links.new(env.outputs["Color"], bg.inputs["Color"])
        return {"background": "photo", "world_strength": strength}
    fac = _procedural_factor(nt, rng, coord.outputs["Generated"])
    nt.links.new(_ramp(nt, rng, fac, int(rng.integers(2, 5))), bg.inputs["Color"])
    return {"background": "procedural", "world_strength": strength}
