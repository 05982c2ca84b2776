"""Animated GLB output: frame 0 is the mesh, every later frame a morph target (its offsets from
frame 0), played by a weights animation with one STEP key per frame at the source fps.

Vertices are split where a vertex has several uvs (glTF attributes are per vertex): the mesh's
vertices come first, in their order, and one more vertex follows for each further uv a vertex
has, so the GLB may have more vertices than the input mesh (an OBJ whose vertices have several
`vt`; a glTF input already has one uv per vertex and keeps its count).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import AtomicOutput
from .gltfdoc import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, BufferBuilder, glb_bytes
from .texture import ImageFile, image_file

DENSE_WEIGHTS_MAX_FRAMES = 1024  # above this the T x (T-1) weight table is stored sparse
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE, REPEAT = 9729, 9987, 33071, 10497


def split_corners(faces: np.ndarray, uv: np.ndarray | None, faces_uv: np.ndarray | None,
                  n_vertices: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Per-vertex layout for glTF: (vertex (M,) original index of each new vertex, uv (M, 2) or
    None, faces (F, 3) into the new vertices). Vertex v stays vertex v, with the uv of its first
    corner (a vertex in no face: uv (0, 0)); each further (vertex, uv) pair is one more vertex,
    appended in order of first use."""
    if uv is None:
        return np.arange(n_vertices), None, faces
    pairs = faces.ravel() * len(uv) + faces_uv.ravel()
    unique, first, inverse = np.unique(pairs, return_index=True, return_inverse=True)
    vert, uvi = unique // len(uv), unique % len(uv)
    order = np.argsort(first, kind="stable")  # pairs in order of first use
    primary = np.zeros(len(unique), bool)
    primary[order[np.unique(vert[order], return_index=True)[1]]] = True  # each vertex's first pair
    extras = order[~primary[order]]
    index = np.empty(len(unique), np.int64)
    index[primary] = vert[primary]
    index[extras] = n_vertices + np.arange(len(extras))
    vuv = np.zeros((n_vertices + len(extras), 2))
    vuv[index] = uv[uvi]
    return np.concatenate([np.arange(n_vertices), vert[extras]]), vuv, index[inverse.ravel()].reshape(faces.shape)


def primitive_vertices(tri: np.ndarray, face_materials: np.ndarray, k: int, n_vertices: int) -> np.ndarray:
    """(M,) ascending: the vertices that faces of material k use in tri (F, 3) and, for the first
    material that faces use, the vertices no face uses (so that every vertex is written)."""
    mine = np.zeros(n_vertices, bool)
    mine[tri[face_materials == k]] = True
    if k == face_materials.min():
        unused = np.ones(n_vertices, bool)
        unused[tri] = False
        mine |= unused
    return np.flatnonzero(mine)


def exact_colors(colors: np.ndarray) -> tuple[np.ndarray, bool]:
    """(COLOR_0 values, normalized) for colours (N, C) in [0, 1]: uint8 or uint16 when every
    colour is k / 255 or k / 65535 exactly (as 8- and 16-bit inputs give), else float32."""
    for dtype in (np.uint8, np.uint16):
        top = float(np.iinfo(dtype).max)
        k = np.rint(colors * top)
        if np.array_equal(k / top, colors):
            return k.astype(dtype), True
    return colors.astype(np.float32), False


def key_times(n_frames: int, fps: float) -> np.ndarray:
    """(T,) float32 times t / fps, each rounded down, so that a player sampling exactly at
    t / fps is at or past key t (STEP keys hold from their time on)."""
    exact = np.arange(n_frames) / fps
    times = exact.astype(np.float32)
    return np.where(times > exact, np.nextafter(times, np.float32(-1)), times)


def weights_accessor(b: BufferBuilder, n_frames: int) -> int:
    """STEP weights (T x (T-1), row-major): frame 0 all zero, frame t has target t-1 at 1."""
    k = n_frames - 1
    if n_frames <= DENSE_WEIGHTS_MAX_FRAMES:
        table = np.vstack([np.zeros((1, k)), np.eye(k)]).astype(np.float32)
        return b.accessor(table.ravel(), "SCALAR")
    t = np.arange(1, n_frames)
    return b.sparse_scalars(n_frames * k, t * k + t - 1, np.ones(k))


def tiled(uv: np.ndarray | None) -> bool:
    """Whether texture coordinates uv (U, 2) leave [0, 1] (a tiled texture: it repeats)."""
    return uv is not None and len(uv) > 0 and bool((uv.min() < 0) | (uv.max() > 1))


def materials(doc: dict, b: BufferBuilder, surfaces: list[tuple[str | None, np.ndarray | ImageFile | None]],
              repeat: bool = False) -> None:
    """Add one matte material per (name, texture) of `surfaces`, named `name` (default "surface"),
    with a baseColorTexture if given: an image encoded as PNG, an ImageFile (PNG or JPEG)
    embedded as it is; sampled clamped to the edge, or repeating (tiled UVs)."""
    images, out = [], []
    for name, texture in surfaces:
        pbr: dict = {"metallicFactor": 0.0, "roughnessFactor": 1.0}
        if texture is not None:
            image = image_file(texture)
            images.append({"bufferView": b.view(image.data), "mimeType": image.mime})
            pbr["baseColorTexture"] = {"index": len(images) - 1, "texCoord": 0}
        out.append({"name": name or "surface", "pbrMetallicRoughness": pbr, "doubleSided": True})
    if images:
        doc["images"] = images
        doc["samplers"] = [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR,
                            "wrapS": REPEAT if repeat else CLAMP_TO_EDGE, "wrapT": REPEAT if repeat else CLAMP_TO_EDGE}]
        doc["textures"] = [{"sampler": 0, "source": k} for k in range(len(images))]
    doc["materials"] = out


def write_glb(out: Path, faces: np.ndarray, positions: np.ndarray, uv: np.ndarray | None,
              faces_uv: np.ndarray | None, fps: float, texture: np.ndarray | ImageFile | None = None,
              colors: np.ndarray | None = None,
              progress: Callable[[int, int], None] | None = None, material_name: str | None = None,
              surfaces: list | None = None, face_materials: np.ndarray | None = None) -> Path:
    """Write one .glb file `out`; returns it.

    faces (F, 3), positions (T, N, 3), uv (U, 2) in OBJ convention (written with v flipped) and
    faces_uv (F, 3), or None; texture (H, W, 3|4) uint8 embedded as PNG baseColorTexture, or an
    ImageFile embedded as it is; colors (N, 3|4) in [0, 1] as COLOR_0 (normalized uint8 or
    uint16 when that holds them exactly, else float32); material_name: the material's name.
    surfaces: several materials, (name, texture) each, instead of texture and material_name,
    with face_materials (F,) each face's index into them: one primitive per material that faces
    use, holding the vertices its faces use (primitive_vertices), so that a mesh whose materials
    have their own vertices, in order (as glTF primitives do), keeps its vertex count and order.
    Positions and offsets are float32; every POSITION accessor has min/max; the animation's
    extras.fps records fps for gvb's reader.
    """
    n_frames = positions.shape[0]
    vertex, vuv, tri = split_corners(faces, uv, faces_uv, positions.shape[1])
    if surfaces is None:
        surfaces, face_materials = [(material_name, texture)], np.zeros(len(tri), np.int64)
    b = BufferBuilder()
    groups = [(k, primitive_vertices(tri, face_materials, k, len(vertex))) for k in range(len(surfaces))
              if (face_materials == k).any()]
    prims, frames = [], []
    for k, own in groups:  # each primitive: the vertices its faces use, and its triangles on them
        pos = np.asarray(positions[:, vertex[own]], np.float32)
        local = np.searchsorted(own, tri[face_materials == k])
        index_type = np.uint16 if len(own) <= 65535 else np.uint32
        attributes = {"POSITION": b.accessor(pos[0], "VEC3", ARRAY_BUFFER, bounds=True)}
        if vuv is not None:
            flipped = (vuv[own] * [1.0, -1.0] + [0.0, 1.0]).astype(np.float32)
            attributes["TEXCOORD_0"] = b.accessor(flipped, "VEC2", ARRAY_BUFFER)
        if colors is not None:
            rgba, normalized = exact_colors(np.asarray(colors[vertex[own]], np.float64))
            attributes["COLOR_0"] = b.accessor(rgba, f"VEC{rgba.shape[1]}", ARRAY_BUFFER, normalized=normalized)
        prims.append({"attributes": attributes, "mode": 4, "material": k,
                      "indices": b.accessor(local.ravel().astype(index_type), "SCALAR", ELEMENT_ARRAY_BUFFER)})
        frames.append(pos)
    targets: list[list[dict]] = [[] for _ in prims]
    for t in range(1, n_frames):
        for own_targets, pos in zip(targets, frames):
            delta = (pos[t].astype(np.float64) - pos[0]).astype(np.float32)
            own_targets.append({"POSITION": b.accessor(delta, "VEC3", ARRAY_BUFFER, bounds=True)})
        if progress is not None:
            progress(t, n_frames)
    mesh: dict = {"name": "animation", "primitives": prims}
    doc: dict = {"asset": {"version": "2.0", "generator": "geovideo_bridge"}, "scene": 0,
                 "scenes": [{"nodes": [0]}], "nodes": [{"name": "animation", "mesh": 0}],
                 "meshes": [mesh]}
    if n_frames > 1:
        for prim, own_targets in zip(prims, targets):
            prim["targets"] = own_targets
        mesh["weights"] = [0.0] * (n_frames - 1)
        mesh["extras"] = {"targetNames": [f"frame_{t + 1}" for t in range(1, n_frames)]}
        times = b.accessor(key_times(n_frames, fps), "SCALAR", bounds=True)
        doc["animations"] = [{
            "name": "frames", "extras": {"fps": float(fps)},
            "samplers": [{"input": times, "output": weights_accessor(b, n_frames),
                          "interpolation": "STEP"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}]
    materials(doc, b, surfaces, tiled(uv))
    doc.update(accessors=b.accessors, bufferViews=b.views, buffers=[{"byteLength": b.size}])
    data = glb_bytes(doc, b.blob())
    with AtomicOutput(out, suffix=".glb") as tmp, open(tmp, "wb") as f:
        f.write(data)
    if progress is not None:
        progress(n_frames, n_frames)
    return out
