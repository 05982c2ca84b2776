"""Vertex animation textures (VATs) in OpenVAT's layout, for playing an animation in a game engine's
vertex shader: OUT.glb (the mesh in its rest pose, frame 0), OUT_vat.png or OUT_vat.exr (every
vertex's offset from the rest pose in every frame) and OUT-remap_info.json (the range that maps
texel values back to offsets, the frame count and rate).

Layout (OpenVAT, https://github.com/sharpen3d/openvat): texel column i mod W, row
floor(i / W) * T + t holds vertex i in frame t (T frames, row 0 at the top of the image). With at
most MAX_WIDTH vertices the texture is one row per frame and one column per vertex, V x T
(OpenVAT's "Use Single Row"); with more, the vertices wrap into k = ceil(V / W) blocks of T rows
each, W and H powers of two chosen as OpenVAT does (the smallest area with W and H within a factor
of 2 of each other, H = next_pow2(k * T)), unused texels zero. The mesh's TEXCOORD_1 (OpenVAT's
VAT_UV, a second UV channel) holds ((i mod W + 0.5) / W, (floor(i / W) * T + 0.5) / H), the
centre of vertex i's frame-0 texel in glTF's convention (v down from the top); frame t is at
TEXCOORD_1 + (0, t / H). Sample with nearest filtering, no mipmaps, linear (not sRGB) colour.

Channels R, G, B are the offset in Blender's Z-up axes, as OpenVAT writes them: (x, -z, y) of the
Y-up coordinates the GLB holds; OpenVAT's engine shaders turn them back ((R, B, -G) in a Y-up
engine). Texel values: "png16" 16-bit codes c, offset = Min + c / 65535 * (Max - Min) per
channel; "exr-half" the same normalized value c / 65535 as a half float (OpenVAT's EXR16);
"exr-float" the float32 offset itself (OpenVAT's EXR32 "No Remap"), so its remap range is the
identity, Min 0 and Max 1.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import AtomicOutput
from ..errors import GvbError
from . import VAT_FORMATS
from .glbwrite import materials, split_corners
from .gltfdoc import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, BufferBuilder, glb_bytes

MAX_WIDTH = 8192   # OpenVAT's widest texture: more vertices wrap
MAX_SIDE = 16384   # the largest texture side engines load


@dataclass(frozen=True)
class VatLayout:
    """Where each vertex's frames lie: vertices V, frames T, texture width W and height H."""

    vertices: int
    frames: int
    width: int
    height: int

    @property
    def wraps(self) -> int:
        """k: blocks of T rows, vertices kW .. kW + W - 1 in block k."""
        return -(-self.vertices // self.width)

    def uv1(self) -> np.ndarray:
        """(V, 2) float32: the centre of each vertex's frame-0 texel, v down from the top row."""
        i = np.arange(self.vertices)
        u = (i % self.width + 0.5) / self.width
        v = ((i // self.width) * self.frames + 0.5) / self.height
        return np.stack([u, v], axis=1).astype(np.float32)

    def place(self, values: np.ndarray) -> np.ndarray:
        """(T, V, C) per-frame vertex values -> the (H, W, C) texture, unused texels zero."""
        t, n, c = values.shape
        k, w = self.wraps, self.width
        rows = np.zeros((t, k * w, c), values.dtype)
        rows[:, :n] = values
        out = np.zeros((self.height, w, c), values.dtype)
        out[:k * t] = rows.reshape(t, k, w, c).transpose(1, 0, 2, 3).reshape(k * t, w, c)
        return out


def vat_layout(n_vertices: int, n_frames: int, max_width: int = MAX_WIDTH) -> VatLayout:
    """OpenVAT's texture size: V x T with at most max_width vertices, else wrapped at a power of
    two W <= max_width, H = next_pow2(ceil(V / W) * T), the smallest area with |log2 W - log2 H|
    <= 1 (the smallest area overall when no W is that square)."""
    if n_vertices <= max_width:
        return VatLayout(n_vertices, n_frames, n_vertices, n_frames)
    options = []
    for e in range(max_width.bit_length()):
        w = 1 << e
        h = 1 << (-(-n_vertices // w) * n_frames - 1).bit_length()
        options.append((abs(math.log2(w) - math.log2(h)) > 1, w * h, w, h))
    _, _, w, h = min(options)
    return VatLayout(n_vertices, n_frames, w, h)


def blender_axes(xyz: np.ndarray) -> np.ndarray:
    """(..., 3) Y-up (x, y, z) -> Blender's Z-up (x, -z, y), the axes of OpenVAT's textures."""
    return np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)


def png16_bytes(image: np.ndarray) -> bytes:
    """PNG file bytes of an (H, W, 3) uint16 RGB image (OpenCV: exact, 16 bits per channel)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))  # OpenCV writes BGR
    if not ok:
        raise ValueError("OpenCV could not encode the PNG")
    return buf.tobytes()


def exr_bytes(image: np.ndarray) -> bytes:
    """OpenEXR file bytes (scanline, ZIP, channels R G B of image's type) of an (H, W, 3) float16
    or float32 image."""
    import OpenEXR

    out = io.BytesIO()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": np.ascontiguousarray(image)}).write(out)
    return out.getvalue()


def encode_offsets(offsets: np.ndarray, lo: np.ndarray, hi: np.ndarray, layout: VatLayout,
                   vat_format: str) -> tuple[bytes, list[float], list[float]]:
    """(T, V, 3) float32 offsets (texture axes) with their range lo, hi (3,) per channel ->
    (image file bytes, remap Min (3,), Max (3,))."""
    if vat_format == "exr-float":
        return exr_bytes(layout.place(offsets)), [0.0] * 3, [1.0] * 3
    norm = (offsets - lo) / np.where(hi > lo, hi - lo, 1.0)
    if vat_format == "png16":
        data = png16_bytes(layout.place(np.round(norm * 65535.0).astype(np.uint16)))
    else:
        data = exr_bytes(layout.place(norm.astype(np.float16)))
    return data, lo.tolist(), hi.tolist()


def remap_info(layout: VatLayout, vat_format: str, fps: float, remap_min: list[float],
               remap_max: list[float], lo: np.ndarray, hi: np.ndarray, names: dict[str, str]) -> dict:
    """OpenVAT's remap JSON ("os-remap" Min / Max / Frames, one looping "animations" entry with
    1-based frames) and a "gvb" entry with the layout, the files and the offsets' own range."""
    rate = int(fps) if float(fps).is_integer() else float(fps)
    return {
        "os-remap": {"Min": remap_min, "Max": remap_max, "Frames": layout.frames},
        "animations": {"animation": {"startFrame": 1, "endFrame": layout.frames, "framerate": rate,
                                     "looping": True}},
        "gvb": {"format": vat_format, "encoding": "offset" if vat_format == "exr-float" else "normalized",
                "vertices": layout.vertices, "frames": layout.frames, "fps": float(fps),
                "width": layout.width, "height": layout.height, "wraps": layout.wraps,
                "rest_frame": 0, "axes": "R, G, B = x, -z, y of the mesh (Blender Z-up, as OpenVAT)",
                "uv": "TEXCOORD_1; frame t at TEXCOORD_1 + (0, t / height), v down from the top",
                "offset_min": lo.tolist(), "offset_max": hi.tolist(), **names},
    }


def vat_glb_bytes(faces: np.ndarray, rest: np.ndarray, uv: np.ndarray | None,
                  faces_uv: np.ndarray | None, uv1: np.ndarray, texture: np.ndarray | None,
                  colors: np.ndarray | None) -> bytes:
    """A static GLB of the rest pose: faces (F, 3), rest (V, 3), TEXCOORD_0 from uv (U, 2, OBJ
    convention) and faces_uv (F, 3) (or uv1 again when there is none: glTF numbers texture
    coordinates from 0), TEXCOORD_1 = uv1 (V, 2), texture as baseColorTexture, colors as COLOR_0.
    Vertices with several uvs are split; each copy keeps its vertex's uv1."""
    vertex, vuv, tri = split_corners(faces, uv, faces_uv, len(rest))
    b = BufferBuilder()
    uv0 = uv1[vertex] if vuv is None else (vuv * [1.0, -1.0] + [0.0, 1.0]).astype(np.float32)
    attributes = {"POSITION": b.accessor(rest[vertex].astype(np.float32), "VEC3", ARRAY_BUFFER, bounds=True),
                  "TEXCOORD_0": b.accessor(uv0, "VEC2", ARRAY_BUFFER),
                  "TEXCOORD_1": b.accessor(uv1[vertex], "VEC2", ARRAY_BUFFER)}
    if colors is not None:
        rgba = np.asarray(colors[vertex], np.float32)
        attributes["COLOR_0"] = b.accessor(rgba, f"VEC{rgba.shape[1]}", ARRAY_BUFFER)
    index_type = np.uint16 if len(vertex) <= 65535 else np.uint32
    prim = {"attributes": attributes, "mode": 4, "material": 0,
            "indices": b.accessor(tri.ravel().astype(index_type), "SCALAR", ELEMENT_ARRAY_BUFFER)}
    doc: dict = {"asset": {"version": "2.0", "generator": "geovideo_bridge"}, "scene": 0,
                 "scenes": [{"nodes": [0]}], "nodes": [{"name": "animation", "mesh": 0}],
                 "meshes": [{"name": "animation", "primitives": [prim]}]}
    materials(doc, b, [(None, texture)])
    doc.update(accessors=b.accessors, bufferViews=b.views, buffers=[{"byteLength": b.size}])
    return glb_bytes(doc, b.blob())


def write_vat(target: Path, faces: np.ndarray, positions, uv: np.ndarray | None,
              faces_uv: np.ndarray | None, fps: float, texture: np.ndarray | None = None,
              colors: np.ndarray | None = None, progress: Callable[[int, int], None] | None = None,
              vat_format: str = "png16", max_width: int = MAX_WIDTH) -> list[Path]:
    """Write TARGET (.glb), STEM_vat.png (or .exr) and STEM-remap_info.json; returns them.

    positions (T, V, 3) float (or a FrameStream, read once in order); the rest of the arguments
    as write_animation's. GvbError when the texture would be taller than MAX_SIDE.
    """
    if vat_format not in VAT_FORMATS:
        raise GvbError(f"unknown VAT format {vat_format!r} (expected one of: {', '.join(VAT_FORMATS)})", target)
    n_frames, n_vertices = positions.shape[:2]
    layout = vat_layout(n_vertices, n_frames, max_width)
    if layout.height > MAX_SIDE:
        raise GvbError(f"the VAT would be {layout.width}x{layout.height} texels, taller than {MAX_SIDE}: "
                       "unpack fewer --frames or a coarser --level", target)
    rest = np.asarray(positions[0], np.float64)
    offsets = np.empty((n_frames, n_vertices, 3), np.float32)
    for t in range(n_frames):
        offsets[t] = blender_axes(np.asarray(positions[t], np.float64) - rest)
        if progress is not None:
            progress(t + 1, n_frames)
    lo, hi = (offsets.min(axis=(0, 1)).astype(np.float64), offsets.max(axis=(0, 1)).astype(np.float64))
    image, remap_min, remap_max = encode_offsets(offsets, lo, hi, layout, vat_format)
    paths = [target, target.with_name(f"{target.stem}_vat{'.png' if vat_format == 'png16' else '.exr'}"),
             target.with_name(f"{target.stem}-remap_info.json")]
    names = {"mesh": paths[0].name, "texture": paths[1].name}
    info = remap_info(layout, vat_format, fps, remap_min, remap_max, lo, hi, names)
    files = [vat_glb_bytes(faces, rest, uv, faces_uv, layout.uv1(), texture, colors), image,
             (json.dumps(info, indent=4) + "\n").encode()]
    with ExitStack() as outputs:
        for path, data in zip(paths, files):
            Path(outputs.enter_context(AtomicOutput(path, suffix=path.suffix))).write_bytes(data)
    return paths
