"""glTF 2.0 / GLB input: every triangle primitive of every mesh node in the scene, merged into one
mesh, posed by morph targets and linear blend skinning, sampled at fps over one animation.

Skinned meshes follow the glTF spec: vertex = sum_k w_k * world(joint_k) * inverseBind_k * v, and
the skinned mesh node's own transform is ignored; other meshes take their node's world transform.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import sparse

from ..animation import Animation, Material
from .gltfanim import channel_at, pick_animation, read_channels, timeline, trs_matrices
from .gltfdoc import Gltf, is_int, load_gltf, read_accessor, read_uri, view_bytes
from .parts import Part, merge_parts
from .texture import read_image
from .validate import check_faces, check_positions

DEFAULT_FPS = 30.0


@dataclass
class Primitive:
    """One triangle primitive at rest: faces (F, 3) int64, positions (V, 3), deltas (K, V, 3)
    morph target POSITION offsets, joints (V, J) int64 and weights (V, J) (J = 0 unskinned),
    uv (V, 2) in OBJ convention or None, colors (V, 3 or 4) or None, image index or None,
    material index or None."""

    faces: np.ndarray
    positions: np.ndarray
    deltas: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    uv: np.ndarray | None
    colors: np.ndarray | None
    image: int | None
    material: int | None = None


def read_gltf(path: str | Path, fps: float | None = None, animation: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> Animation:
    """Read a .gltf or .glb file as an Animation sampled at `fps`.

    animation: the name (or index) of the animation to play; None means the first. A file
    without animations gives one frame (the rest pose).
    fps: None means the animation's extras.fps when it has one (files gvb wrote), else 30.
    Frames are at k / fps for k = 0 .. floor(duration * fps). uv and texture come from the
    baseColorTexture (v flipped to OBJ convention), colors from COLOR_0. Primitives with
    different materials (or base colour textures) give the Animation's materials and
    face_materials, each with its name and texture.
    """
    g = load_gltf(path)
    parent = node_parents(g)
    order = node_order(g, parent)
    instances = scene_mesh_nodes(g, parent, order)
    mesh_of = {n: g.items("nodes")[n]["mesh"] for n in instances}
    meshes: dict[int, list[Primitive]] = {}
    for n, m in mesh_of.items():
        g.item("meshes", m, f"node {n}")
        if m not in meshes:
            meshes[m] = read_primitives(g, m)
    n_targets = {n: _n_targets(meshes[m]) for n, m in mesh_of.items()}
    index = pick_animation(g, animation)
    channels = read_channels(g, index, n_targets) if index is not None else []
    rate = float(fps) if fps is not None else animation_fps(g, index)
    times = timeline(g, channels, rate)
    tracks = {(c.node, c.path): channel_at(c, times) for c in channels}
    world = world_matrices(g, parent, order, tracks, len(times))
    parts = [part for n in instances for part in pose(g, n, meshes, world, tracks)]
    if not parts:
        raise g.fail("has no triangle meshes in its scene")
    mesh = merge_parts(parts)
    check_positions(mesh.positions, g.path)
    one = read_material(g, mesh.material if mesh.material is not None else only_material(g), mesh.texture)
    if progress is not None:
        progress(len(times), len(times))
    return Animation(faces=check_faces(mesh.faces, mesh.positions.shape[1], g.path),
                     positions=mesh.positions, fps=rate, source=str(g.path), uv=mesh.uv,
                     faces_uv=mesh.faces_uv, texture=one.texture, colors=mesh.colors,
                     texture_file=one.texture_file, material=one.name,
                     materials=tuple(read_material(g, m, image) for m, image in mesh.groups),
                     face_materials=mesh.face_groups)


def only_material(g: Gltf) -> int | None:
    """0 when the file has exactly one material, else None."""
    return 0 if len(g.items("materials")) == 1 else None


def read_material(g: Gltf, index: int | None, image: int | None) -> Material:
    """Material `index` (its name, when it has one) with image `image` decoded as its texture."""
    entry = g.items("materials")[index] if index is not None else None
    name = entry.get("name") if isinstance(entry, dict) else None
    encoded = image_bytes(g, image) if image is not None else None
    return Material(name=name if isinstance(name, str) and name else None,
                    texture=read_image(encoded, g.path) if encoded is not None else None, texture_file=encoded)


def animation_fps(g: Gltf, index: int | None) -> float:
    """extras.fps of animation `index` if it is a positive number, else 30."""
    extras = g.items("animations")[index].get("extras") if index is not None else None
    value = extras.get("fps") if isinstance(extras, dict) else None
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < 1e6
    return float(value) if ok else DEFAULT_FPS


# ---------------------------------------------------------------- node hierarchy

def node_parents(g: Gltf) -> list[int]:
    """parent[n] of every node (-1 for roots); a node with two parents is an error."""
    nodes = g.items("nodes")
    parent = [-1] * len(nodes)
    for n in range(len(nodes)):
        children = g.item("nodes", n, "nodes").get("children", [])
        if not isinstance(children, list):
            raise g.fail(f"node {n}: children must be an array")
        for c in children:
            g.item("nodes", c, f"node {n} children")
            if parent[c] != -1 or c == n:
                raise g.fail(f"node {c} has more than one parent (node hierarchy is not a tree)")
            parent[c] = n
    return parent


def node_order(g: Gltf, parent: list[int]) -> list[int]:
    """All nodes, every parent before its children; a cycle is an error."""
    children: list[list[int]] = [[] for _ in parent]
    for c, p in enumerate(parent):
        if p >= 0:
            children[p].append(c)
    order = [n for n, p in enumerate(parent) if p < 0]
    for n in order:  # grows while iterating: breadth first
        order.extend(children[n])
    if len(order) < len(parent):
        raise g.fail("the node hierarchy has a cycle")
    return order


def scene_mesh_nodes(g: Gltf, parent: list[int], order: list[int]) -> list[int]:
    """Nodes with a mesh in the default scene (all root nodes without scenes), parents first."""
    scenes = g.items("scenes")
    if scenes:
        scene = g.item("scenes", g.doc.get("scene", 0), "scene")
        roots = scene.get("nodes", [])
        if not isinstance(roots, list):
            raise g.fail("scene nodes must be an array")
        for r in roots:
            g.item("nodes", r, "scene")
    else:
        roots = [n for n, p in enumerate(parent) if p < 0]
    inside = set(roots)
    for n in order:
        if parent[n] in inside:
            inside.add(n)
    found = [n for n in order if n in inside and "mesh" in g.items("nodes")[n]]
    if not found:
        raise g.fail("has no mesh in its scene")
    return found


def _vector(g: Gltf, node: dict, key: str, default: list[float], where: str) -> np.ndarray:
    try:
        out = np.asarray(node.get(key, default), dtype=np.float64)
    except (TypeError, ValueError):
        out = None
    if out is None or out.shape != (len(default),) or not np.isfinite(out).all():
        raise g.fail(f"{where}: {key} must be {len(default)} finite numbers")
    return out


def world_matrices(g: Gltf, parent: list[int], order: list[int],
                   tracks: dict[tuple[int, str], np.ndarray], n_frames: int) -> np.ndarray:
    """(T, N, 4, 4) world matrix of every node at every sampled time."""
    nodes = g.items("nodes")
    world = np.empty((n_frames, len(nodes), 4, 4))
    for n in order:
        node, where = nodes[n], f"node {n}"
        animated = [p for p in ("translation", "rotation", "scale") if (n, p) in tracks]
        if "matrix" in node:
            if animated:
                raise g.fail(f"{where} has a matrix and is animated (only TRS can be)")
            local = _vector(g, node, "matrix", [0.0] * 16, where).reshape(4, 4).T[None]
        else:
            t = tracks.get((n, "translation"), _vector(g, node, "translation", [0.0] * 3, where)[None])
            r = tracks.get((n, "rotation"), _vector(g, node, "rotation", [0, 0, 0, 1.0], where)[None])
            s = tracks.get((n, "scale"), _vector(g, node, "scale", [1.0] * 3, where)[None])
            size = max(len(t), len(r), len(s))
            try:
                local = trs_matrices(*(np.broadcast_to(a, (size, a.shape[1])) for a in (t, r, s)))
            except ValueError:
                raise g.fail(f"{where}: rotation is not a valid quaternion") from None
        world[:, n] = local if parent[n] < 0 else world[:, parent[n]] @ local
    return world


# ---------------------------------------------------------------- meshes at rest

def _n_targets(prims: list[Primitive]) -> int:
    return prims[0].deltas.shape[0] if prims else 0


def read_primitives(g: Gltf, index: int) -> list[Primitive]:
    """The triangle primitives of mesh `index` (points and lines are skipped)."""
    mesh = g.item("meshes", index, "a node")
    prims = mesh.get("primitives")
    if not isinstance(prims, list) or not prims:
        raise g.fail(f"mesh {index} has no primitives")
    out = [read_primitive(g, index, p, prim) for p, prim in enumerate(prims)]
    out = [p for p in out if p is not None]
    if len({p.deltas.shape[0] for p in out}) > 1:
        raise g.fail(f"mesh {index}: primitives have different numbers of morph targets")
    return out


def _attribute(g: Gltf, attrs: dict, name: str, widths: tuple[int, ...], n: int,
               where: str) -> np.ndarray:
    arr = read_accessor(g, attrs[name], f"{where} {name}")
    if arr.shape[1] not in widths or len(arr) != n:
        raise g.fail(f"{where}: {name} has {len(arr)} x {arr.shape[1]} values, expected {n} x "
                     f"{' or '.join(map(str, widths))}")
    if not np.isfinite(arr).all():
        raise g.fail(f"{where}: {name} has NaN or inf values")
    return arr


def triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """(F, 3) triangles of an index list drawn as TRIANGLES (4), TRIANGLE_STRIP (5) or FAN (6)."""
    if mode == 4:
        return idx[:len(idx) // 3 * 3].reshape(-1, 3)
    k = np.arange(max(len(idx) - 2, 0))
    if mode == 5:  # every other strip triangle is flipped to keep the winding
        return np.stack([idx[k], idx[k + 1 + k % 2], idx[k + 2 - k % 2]], axis=1)
    return np.stack([idx[k + 1], idx[k + 2], np.full_like(k, idx[0]) if len(k) else k], axis=1)


def read_primitive(g: Gltf, m: int, p: int, prim: object) -> Primitive | None:
    where = f"mesh {m} primitive {p}"
    if not isinstance(prim, dict) or not isinstance(prim.get("attributes"), dict):
        raise g.fail(f"{where} has no attributes")
    mode = prim.get("mode", 4)
    if mode not in range(7):
        raise g.fail(f"{where}: unknown mode {mode!r}")
    if mode < 4:
        return None
    attrs = prim["attributes"]
    if "POSITION" not in attrs:
        raise g.fail(f"{where} has no POSITION attribute")
    pos = read_accessor(g, attrs["POSITION"], f"{where} POSITION")
    if pos.shape[1] != 3:
        raise g.fail(f"{where}: POSITION must be VEC3")
    n = len(pos)
    if "indices" in prim:
        idx = read_accessor(g, prim["indices"], f"{where} indices")
        if idx.shape[1] != 1 or idx.dtype != np.int64:
            raise g.fail(f"{where}: indices must be unsigned integer scalars")
        idx = idx[:, 0]
        if len(idx) and (idx.min() < 0 or idx.max() >= n):
            raise g.fail(f"{where}: index {int(idx.max())} out of range ({n} vertices)")
    else:
        idx = np.arange(n)
    faces = triangles(idx, mode)
    if len(faces) == 0:
        return None
    targets = prim.get("targets", [])
    if not isinstance(targets, list) or not all(isinstance(t, dict) for t in targets):
        raise g.fail(f"{where}: targets must be an array of objects")
    deltas = np.zeros((len(targets), n, 3))
    for k, target in enumerate(targets):
        if "POSITION" in target:
            deltas[k] = _attribute(g, target, "POSITION", (3,), n, f"{where} target {k}")
    joints, weights = _skin_attributes(g, attrs, n, where)
    image, uv_set = base_color_image(g, prim, where)
    uv = None
    if f"TEXCOORD_{uv_set}" in attrs:
        uv = _attribute(g, attrs, f"TEXCOORD_{uv_set}", (2,), n, where) * [1.0, -1.0] + [0.0, 1.0]
    elif image is not None:
        raise g.fail(f"{where}: its material's texture uses TEXCOORD_{uv_set}, which it lacks")
    colors = None
    if "COLOR_0" in attrs:
        colors = np.clip(_attribute(g, attrs, "COLOR_0", (3, 4), n, where).astype(float), 0, 1)
    material = prim.get("material")  # checked by base_color_image
    return Primitive(faces.astype(np.int64), pos, deltas, joints, weights, uv, colors,
                     image if uv is not None else None, material)


def _skin_attributes(g: Gltf, attrs: dict, n: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    """JOINTS_k / WEIGHTS_k sets side by side: (V, 4 * sets) int64 and float64."""
    joints, weights = [], []
    k = 0
    while f"JOINTS_{k}" in attrs or f"WEIGHTS_{k}" in attrs:
        if f"JOINTS_{k}" not in attrs or f"WEIGHTS_{k}" not in attrs:
            raise g.fail(f"{where} has only one of JOINTS_{k} and WEIGHTS_{k}")
        j = _attribute(g, attrs, f"JOINTS_{k}", (4,), n, where)
        if j.dtype != np.int64:
            raise g.fail(f"{where}: JOINTS_{k} must be unsigned integers")
        joints.append(j)
        weights.append(_attribute(g, attrs, f"WEIGHTS_{k}", (4,), n, where).astype(float))
        k += 1
    if not joints:
        return np.zeros((n, 0), np.int64), np.zeros((n, 0))
    return np.hstack(joints), np.hstack(weights)


def base_color_image(g: Gltf, prim: dict, where: str) -> tuple[int | None, int]:
    """(image index or None, TEXCOORD set) of the primitive material's baseColorTexture."""
    if "material" not in prim:
        return None, 0
    material = g.item("materials", prim["material"], where)
    pbr = material.get("pbrMetallicRoughness")
    info = pbr.get("baseColorTexture") if isinstance(pbr, dict) else None
    if not isinstance(info, dict):
        return None, 0
    at = f"material {prim['material']}"
    texture = g.item("textures", info.get("index"), at)
    uv_set = info.get("texCoord", 0)
    if not is_int(uv_set) or uv_set < 0:
        raise g.fail(f"{at}: texCoord must be a non-negative integer")
    if "source" not in texture:  # an image only an extension (KTX2, WebP) provides
        return None, uv_set
    g.item("images", texture["source"], f"texture {info.get('index')}")
    return texture["source"], uv_set


def image_bytes(g: Gltf, index: int) -> bytes:
    """The encoded bytes of image `index` (from its bufferView or its URI)."""
    image = g.item("images", index, "texture")
    if "bufferView" in image:
        buffer, offset, length, _ = view_bytes(g, image["bufferView"], f"image {index}")
        return buffer[offset:offset + length]
    if "uri" in image:
        return read_uri(g, image["uri"], f"image {index}")
    raise g.fail(f"image {index} has neither a uri nor a bufferView")


# ---------------------------------------------------------------- posing

def pose(g: Gltf, n: int, meshes: dict[int, list[Primitive]], world: np.ndarray,
         tracks: dict[tuple[int, str], np.ndarray]) -> list[Part]:
    """The primitives of mesh node n posed at every sampled time, as Parts (positions (T, V, 3))."""
    node = g.items("nodes")[n]
    mesh = g.items("meshes")[node["mesh"]]
    prims = meshes[node["mesh"]]
    n_frames, k = world.shape[0], _n_targets(prims)
    weights = tracks.get((n, "weights"))
    if weights is None:
        default = node.get("weights", mesh.get("weights", [0.0] * k))
        weights = np.broadcast_to(_vector(g, {"weights": default}, "weights", [0.0] * k,
                                          f"node {n}"), (n_frames, k))
    parts = []
    for p, prim in enumerate(prims):
        v = len(prim.positions)
        pos = np.broadcast_to(prim.positions, (n_frames, v, 3))
        if k:
            pos = pos + (sparse.csr_matrix(weights) @ prim.deltas.reshape(k, -1)).reshape(-1, v, 3)
        if "skin" in node:
            pos = skin(g, node["skin"], world, prim, pos, f"node {n} (mesh {node['mesh']})")
        else:
            m = world[:, n]
            pos = np.einsum("tij,tvj->tvi", m[:, :3, :3], pos) + m[:, None, :3, 3]
        parts.append(Part(prim.faces, pos, prim.uv, prim.faces if prim.uv is not None else None,
                          prim.colors, prim.image, prim.material))
    return parts


def skin(g: Gltf, index: object, world: np.ndarray, prim: Primitive, pos: np.ndarray,
         where: str) -> np.ndarray:
    """Linear blend skinning of pos (T, V, 3) by skin `index`: (T, V, 3) in world space.

    Weights are normalized per vertex; a vertex with all-zero weights follows its first joint.
    """
    sk = g.item("skins", index, where)
    joints = sk.get("joints")
    if not isinstance(joints, list) or not joints:
        raise g.fail(f"skin {index} has no joints")
    for j in joints:
        g.item("nodes", j, f"skin {index} joints")
    n_joints = len(joints)
    ibm = np.broadcast_to(np.eye(4), (n_joints, 4, 4))
    if "inverseBindMatrices" in sk:
        m = read_accessor(g, sk["inverseBindMatrices"], f"skin {index} inverseBindMatrices")
        if m.shape[1] != 16 or len(m) < n_joints:
            raise g.fail(f"skin {index}: inverseBindMatrices must be {n_joints} MAT4")
        ibm = m[:n_joints].reshape(n_joints, 4, 4).transpose(0, 2, 1)  # column-major
    if prim.joints.shape[1] == 0:
        raise g.fail(f"{where} has a skin but its primitive lacks JOINTS_0 / WEIGHTS_0")
    if prim.joints.min() < 0 or prim.joints.max() >= n_joints:
        raise g.fail(f"{where}: joint index {int(prim.joints.max())} out of range "
                     f"(skin {index} has {n_joints} joints)")
    w = np.maximum(prim.weights, 0.0)
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), np.eye(1, w.shape[1]))
    out = np.empty(pos.shape)
    for t in range(pos.shape[0]):
        mats = (world[t, joints] @ ibm)[:, :3, :]                    # (J, 3, 4)
        blend = np.einsum("vk,vkij->vij", w, mats[prim.joints])     # (V, 3, 4)
        out[t] = np.einsum("vij,vj->vi", blend[:, :, :3], pos[t]) + blend[:, :, 3]
    return out
