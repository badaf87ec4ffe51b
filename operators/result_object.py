"""The point object a reconstruction makes: a mesh of vertices with a colour attribute,
shown as points by a Geometry Nodes "Mesh to Points" modifier.

The object keeps the path of its result cache in the custom property `surfacenet_cache`
(and its job folder in `surfacenet_job`), so the live sliders can re-extract its points.
With the Mesh option a second object beside it holds the surface mesh (surface_mesh.py) as
triangles with the same "Col" vertex colours; `obj.surfacenet.mesh_object` points to it.
"""
from __future__ import annotations

import bpy
import numpy as np

#: Custom properties on a result object.
CACHE_KEY = "surfacenet_cache"
JOB_KEY = "surfacenet_job"
#: On a result's mesh object (the Mesh option): the name of the point object it belongs to.
MESH_OF_KEY = "surfacenet_mesh_of"
#: Name of the colour attribute (POINT domain, byte colour, sRGB).
COLOR_ATTRIBUTE = "Col"
NODE_GROUP_NAME = "SurfaceNet Points"
MATERIAL_NAME = "SurfaceNet Points"
MODIFIER_NAME = "SurfaceNet Points"
RADIUS_SOCKET = "Radius"
MATERIAL_SOCKET = "Material"
#: Evaluate's per-point distance (FLOAT) and its colour map (BYTE_COLOR), and their material.
ERROR_ATTRIBUTE = "Error"
ERROR_COLOR_ATTRIBUTE = "ErrorCol"
ERROR_MATERIAL_NAME = "SurfaceNet Error"


def _set_vertex_colors(mesh, colors: np.ndarray) -> None:
    """colors (V, 3) uint8 → the mesh's per-vertex colour attribute (sRGB), active and rendered."""
    attr = mesh.color_attributes.get(COLOR_ATTRIBUTE)
    if attr is None:
        attr = mesh.color_attributes.new(COLOR_ATTRIBUTE, "BYTE_COLOR", "POINT")
    rgba = np.ones((len(colors), 4), dtype=np.float32)
    rgba[:, :3] = colors / np.float32(255.0)
    attr.data.foreach_set("color_srgb", rgba.ravel())
    mesh.color_attributes.active_color = attr
    mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index
    mesh.update()


def is_result(obj) -> bool:
    """Whether obj is a point object made by SurfaceNet."""
    return obj is not None and obj.type == "MESH" and CACHE_KEY in obj.keys()


def result_objects(scene) -> list:
    """The scene's SurfaceNet point objects."""
    return [o for o in scene.objects if is_result(o)]


def set_points(mesh, points: np.ndarray, colors: np.ndarray) -> None:
    """Replace the mesh's geometry with vertices at points (N, 3) coloured by colors (N, 3) uint8."""
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    if len(points) != len(colors):
        raise ValueError(f"{len(points)} points but {len(colors)} colours")
    mesh.clear_geometry()
    n = len(points)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", points.ravel())
    _set_vertex_colors(mesh, colors)


def get_points(mesh) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's vertices (N, 3) float64 and their colours (N, 3) uint8 (grey without "Col")."""
    n = len(mesh.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    attr = mesh.color_attributes.get(COLOR_ATTRIBUTE)
    if attr is None or attr.domain != "POINT":
        return co.reshape(-1, 3).astype(np.float64), np.full((n, 3), 200, np.uint8)
    rgba = np.empty(n * 4, dtype=np.float32)
    attr.data.foreach_get("color_srgb", rgba)
    cols = np.clip(np.round(rgba.reshape(-1, 4)[:, :3] * 255.0), 0, 255).astype(np.uint8)
    return co.reshape(-1, 3).astype(np.float64), cols


def set_mesh(mesh, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> None:
    """Replace the mesh's geometry with triangles: vertices (V, 3), faces (F, 3) int, vertex
    colours (V, 3) uint8 as the "Col" attribute."""
    verts = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
    tris = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    if len(verts) != len(colors):
        raise ValueError(f"{len(verts)} vertices but {len(colors)} colours")
    mesh.clear_geometry()
    n, f = len(verts), len(tris)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", verts.ravel())
    mesh.loops.add(3 * f)
    mesh.loops.foreach_set("vertex_index", tris.ravel())
    mesh.polygons.add(f)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * f, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(f, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    _set_vertex_colors(mesh, colors)


def mesh_object_of(obj):
    """The mesh object beside a result's points (Mesh option), or None."""
    mobj = obj.surfacenet.mesh_object if is_result(obj) else None
    return mobj if mobj is not None and mobj.name in bpy.data.objects else None


def ensure_mesh_object(obj):
    """The result's mesh object, made beside the points (same collections and transform) when
    it has none; it shows the photo colours with the points' material."""
    mobj = mesh_object_of(obj)
    if mobj is not None:
        return mobj
    name = unique_object_name(f"{obj.name} Mesh")
    mobj = bpy.data.objects.new(name, bpy.data.meshes.new(name))
    mobj[MESH_OF_KEY] = obj.name
    for coll in obj.users_collection:
        coll.objects.link(mobj)
    mobj.matrix_world = obj.matrix_world.copy()
    mobj.data.materials.append(points_material())
    obj.surfacenet.mesh_object = mobj
    return mobj


def remove_mesh_object(obj) -> None:
    """Delete a result's mesh object (and its mesh, when nothing else uses it)."""
    mobj = mesh_object_of(obj)
    obj.surfacenet.mesh_object = None
    if mobj is not None:
        mesh = mobj.data
        bpy.data.objects.remove(mobj)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)


def get_mesh(mesh) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of a mesh object's data: vertices (V, 3) float64, faces (F, 3) int64."""
    n, f = len(mesh.vertices), len(mesh.polygons)
    co = np.empty(n * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    return co.reshape(-1, 3).astype(np.float64), loops.reshape(f, 3).astype(np.int64)


def points_material(name: str = MATERIAL_NAME, attribute: str = COLOR_ATTRIBUTE):
    """The shared material reading the "Col" attribute (made once per file)."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5.0 makes node trees on request
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next((n for n in nt.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
        out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
        nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = attribute
    attr.location = (bsdf.location.x - 300, bsdf.location.y)
    nt.links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 1.0
    # The photos' colours already hold their lighting: emit them too, so renders match.
    if "Emission Color" in bsdf.inputs:
        nt.links.new(attr.outputs["Color"], bsdf.inputs["Emission Color"])
        bsdf.inputs["Emission Strength"].default_value = 0.6
    mat.diffuse_color = (0.8, 0.8, 0.8, 1.0)
    return mat


def points_node_group():
    """The shared Geometry Nodes group: Mesh to Points (radius input) → Set Material
    (material input: the colour material, or Evaluate's error material)."""
    ng = bpy.data.node_groups.get(NODE_GROUP_NAME)
    if ng is not None and ng.bl_idname == "GeometryNodeTree":
        return ng
    ng = bpy.data.node_groups.new(NODE_GROUP_NAME, "GeometryNodeTree")
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    radius = ng.interface.new_socket(name=RADIUS_SOCKET, in_out="INPUT", socket_type="NodeSocketFloat")
    radius.default_value = 0.005
    radius.min_value = 0.0
    radius.subtype = "DISTANCE"
    mat_socket = ng.interface.new_socket(name=MATERIAL_SOCKET, in_out="INPUT", socket_type="NodeSocketMaterial")
    mat_socket.default_value = points_material()
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin = ng.nodes.new("NodeGroupInput")
    gout = ng.nodes.new("NodeGroupOutput")
    m2p = ng.nodes.new("GeometryNodeMeshToPoints")
    m2p.mode = "VERTICES"
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    gin.location, m2p.location, setmat.location, gout.location = (-400, 0), (-150, 0), (100, 0), (350, 0)
    ng.links.new(gin.outputs["Geometry"], m2p.inputs["Mesh"])
    ng.links.new(gin.outputs[RADIUS_SOCKET], m2p.inputs["Radius"])
    ng.links.new(m2p.outputs["Points"], setmat.inputs["Geometry"])
    ng.links.new(gin.outputs[MATERIAL_SOCKET], setmat.inputs["Material"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs["Geometry"])
    return ng


def points_modifier(obj):
    """The object's "Mesh to Points" modifier, or None."""
    mod = obj.modifiers.get(MODIFIER_NAME)
    return mod if mod is not None and mod.type == "NODES" else None


def radius_identifier(ng) -> str:
    return ng.interface.items_tree[RADIUS_SOCKET].identifier


def get_radius(obj) -> float | None:
    mod = points_modifier(obj)
    if mod is None or mod.node_group is None:
        return None
    return float(mod[radius_identifier(mod.node_group)])


def set_radius(obj, radius: float) -> None:
    mod = points_modifier(obj)
    if mod is not None and mod.node_group is not None:
        mod[radius_identifier(mod.node_group)] = float(radius)
        obj.update_tag()


def set_material(obj, mat) -> None:
    """Show obj's points with mat (the colour or the error material)."""
    mod = points_modifier(obj)
    if mod is None or mod.node_group is None or MATERIAL_SOCKET not in mod.node_group.interface.items_tree:
        return
    mod[mod.node_group.interface.items_tree[MATERIAL_SOCKET].identifier] = mat
    obj.update_tag()


def show_errors(obj, on: bool) -> None:
    """Colour obj's points by Evaluate's error map (on) or by the photos (off)."""
    if on and obj.data.color_attributes.get(ERROR_COLOR_ATTRIBUTE) is not None:
        set_material(obj, points_material(ERROR_MATERIAL_NAME, ERROR_COLOR_ATTRIBUTE))
    else:
        set_material(obj, points_material())


def unique_object_name(base: str) -> str:
    """base, or base_2, base_3, … : a name no object or mesh has yet."""
    if base not in bpy.data.objects and base not in bpy.data.meshes:
        return base
    i = 2
    while f"{base}_{i}" in bpy.data.objects or f"{base}_{i}" in bpy.data.meshes:
        i += 1
    return f"{base}_{i}"


def remove_results(scene) -> list[str]:
    """Delete the scene's earlier SurfaceNet objects (and meshes nothing else uses)."""
    names = []
    for obj in result_objects(scene):
        remove_mesh_object(obj)
        mesh = obj.data
        names.append(obj.name)
        bpy.data.objects.remove(obj)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    return names


def make_result_object(scene, name: str, points: np.ndarray, colors: np.ndarray, cache_path: str,
                       job_dir: str = "", radius: float = 0.005, replace: bool = False, collection=None,
                       view_layer=None):
    """A new point object in the scene, selected and active; with replace, earlier results go.

    points: (N, 3) world coordinates; colors: (N, 3) uint8.
    """
    if replace:
        remove_results(scene)
    name = unique_object_name(name)
    mesh = bpy.data.meshes.new(name)
    set_points(mesh, points, colors)
    obj = bpy.data.objects.new(name, mesh)
    obj[CACHE_KEY] = str(cache_path)
    obj[JOB_KEY] = str(job_dir)
    (collection or scene.collection).objects.link(obj)
    mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
    mod.node_group = points_node_group()
    set_radius(obj, radius)
    set_material(obj, points_material())
    layer = view_layer or scene.view_layers[0]
    for o in layer.objects:
        if o.select_get(view_layer=layer):
            o.select_set(False, view_layer=layer)
    obj.select_set(True, view_layer=layer)
    layer.objects.active = obj
    return obj
