"""Decoding: a packed file opened and checked once, its frames decoded (only those a selection
needs), seam-closed, and read as meshes at a level of detail or on the input's own connectivity."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ..animation import Material
from ..coding import CODECS, codec_of
from ..coding.codec import StreamCodec
from ..container.sideband import Limits, Sideband, decode_sideband
from ..container.track import GvbFile, check_track, open_gvb
from ..container.video import VideoTrack
from ..errors import GvbError
from ..ffmpeg import Y4M_FRAME
from ..gim.gridmesh import GridMesh, atlas_grid_mesh, grid_mesh
from ..gim.levels import decimate, level_groups, level_groups_in, level_pixels, level_size, max_level
from ..gim.lookup import sample_vertices
from ..gim.quantize import dequantize
from ..gim.seams import closed_vertices, seam_closer
from .frames import select_frames

Progress = Callable[[int, int], None]


def open_packed(path, limits: Limits | None = None) -> tuple[GvbFile, Sideband]:
    """(the parsed file, its checked sideband, of any format version) for a packed file whose
    track agrees with the sideband (codec, image size, frame count). limits: what the file may ask
    for (None: those in effect, see container/sideband.py)."""
    file = open_gvb(path)
    sideband = decode_sideband(*file.sideband_parts(), path, CODECS, limits)
    codec = codec_of(sideband.codec, path)
    check_track(file.track, codec.codec_id, sideband.image.size, sideband.frames, path, codec.picture(sideband.image.size))
    return file, sideband


def read_header(path, limits: Limits | None = None) -> Sideband:
    """The checked sideband of a packed file (see open_packed)."""
    return open_packed(path, limits)[1]


def levels_of(sideband: Sideband) -> int:
    """The coarsest level of detail a file offers: its atlas's levels, or for one chart filling the
    image gim/levels.py max_level."""
    if sideband.atlas is not None:
        return sideband.atlas.levels
    return max_level(sideband.image.size, (p for node in sideband.cut_nodes for p in node.pixels))


def file_grid_mesh(sideband: Sideband, level: int = 0) -> GridMesh:
    """The grid mesh of a file's charts at a level of detail, from the sideband alone."""
    step = 1 << level
    if sideband.atlas is None:
        return grid_mesh(sideband.image.size, sideband.seams.groups, step)
    return atlas_grid_mesh(sideband.image.size, sideband.atlas.rects, sideband.seams.groups, step)


@dataclass
class Decoded:
    """A decoded geometry video as a mesh sequence (what `unpack` returns).

    positions: (T', M, 3) float64 for the decoded frames (display indices in `frames`);
    faces (F, 3) over the M vertices: the welded grid mesh at the decoded level, or the input's
    own faces with original connectivity; uv (U, 2) in [0, 1] with faces_uv (F, 3), or None;
    fps: the decoded frames' rate (the file's, divided by a frame step); texture (H, W, C) uint8
    and colors (M, C) float64 in [0, 1] when the file has them; grid: the grid mesh (None with
    original connectivity); images: (T', n, n, 3) float64 seam-closed geometry images at the
    decoded level if kept;
    with original connectivity, texture_file (formats.texture.ImageFile): the input's texture file
    byte for byte, and material: its material's name (None when absent); for an input with
    several materials, materials (animation.Material each) and face_materials (F,) instead.
    """

    positions: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    faces_uv: np.ndarray | None
    fps: float
    frames: list[int]
    sideband: Sideband
    grid: GridMesh | None = None
    texture: np.ndarray | None = None
    colors: np.ndarray | None = None
    images: np.ndarray | None = None
    texture_file: object = None
    material: str | None = None
    materials: tuple = ()
    face_materials: np.ndarray | None = None


def decode_codes(source: GvbFile | str | os.PathLike, sideband: Sideband,
                 wanted: list[int] | None = None, level: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) for the `wanted` frames (default
    all) of a packed file (parsed, or its path), in display order. Reads and decodes only the
    stored frames those need: from the I-frame that starts their GOP. level: a level of detail L,
    decoded at its size (n, n, 3), n = (N - 1) / 2^L + 1 (coding/sequence.py decode_track: the
    wavelet coder stops before its L finest levels of bands; the other codecs give every 2^L-th
    row and column exactly)."""
    from ..coding.sequence import decode_track  # prediction and temporal transforms: not for the looked-up path

    file = source if isinstance(source, GvbFile) else open_gvb(source)
    return decode_track(codec_of(sideband.codec, file.path), file.track, sideband, file.path, wanted, level)


def decode_images(file: GvbFile, sideband: Sideband, wanted: list[int] | None = None,
                  progress: Progress | None = None, level: int = 0,
                  codes: Iterator[tuple[int, np.ndarray]] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, dequantized seam-closed geometry image (n, n, 3) float64 at a level of
    detail, (N, N, 3) at level 0) for the wanted frames (default all), in display order. codes:
    decode_codes of those frames if started already (else it starts now)."""
    q = sideband.quantization
    close = seam_closer(level_groups(sideband.seams.groups, sideband.image.size, level))
    top = (1 << q.bits) - 1
    codes = decode_codes(file, sideband, wanted, level) if codes is None else codes
    return ((t, close(dequantize(np.clip(c, 0, top), q.bbox_min, q.bbox_max, q.bits)))
            for t, c in _counted(codes, sideband, wanted, progress))


def _counted(items: Iterator, sideband: Sideband, wanted: list[int] | None, progress: Progress | None) -> Iterator:
    """items, with progress(done, total) called after each."""
    total = sideband.frames if wanted is None else len(wanted)
    for done, item in enumerate(items, start=1):
        yield item
        if progress:
            progress(done, total)


@dataclass(frozen=True)
class MeshReader:
    """How decoded images become meshes at a level of detail: vertices (M, 3) of a seam-closed
    image of the level (n, n, 3), the faces, UVs, colours; from_codes: vertices (M, 3) straight
    from a frame's decoded codes (n, n, 3), the same values without building the closed image
    (gim/seams.py closed_vertices; None with original connectivity, which samples the whole image)."""

    n_vertices: int
    vertices: Callable[[np.ndarray], np.ndarray]
    faces: np.ndarray
    uv: np.ndarray | None
    faces_uv: np.ndarray | None
    grid: GridMesh | None
    texture: np.ndarray | None
    colors: np.ndarray | None
    texture_file: object = None  # formats.texture.ImageFile: the input's texture as it came
    material: str | None = None
    materials: tuple = ()  # animation.Material of each of the input's materials, when several
    face_materials: np.ndarray | None = None
    from_codes: Callable[[np.ndarray], np.ndarray] | None = None


def mesh_reader(file: GvbFile, sideband: Sideband, level: int = 0, original_connectivity: bool = False,
                dtype=np.float64) -> MeshReader:
    """The MeshReader for a file at a level of detail (one of its levels: check_level), on the grid
    mesh or the input's own connectivity; dtype: of from_codes' vertices."""
    path = file.path
    size = sideband.image.size
    attached = sideband.attachments
    colors_img = None
    if attached:
        from ..formats.texture import ImageFile, read_image  # PIL: only for files with attachments
    if "colors" in attached:
        colors_img = read_image(_attachment(file, attached["colors"]), path)
        colors_img = colors_img.astype(np.float64) / 255
    if original_connectivity:
        from ..gim import original

        if "connectivity" not in attached:
            raise GvbError("the file has no original connectivity (pack it with --keep-connectivity)", path)
        orig = original.decode(_attachment(file, attached["connectivity"]), size, path)
        places = orig.places / (1 << level)
        colors = orig.colors  # version 1 files: sampled from the colour image
        if colors is None and colors_img is not None:
            colors = original.sample(decimate(colors_img, level), places)  # as the positions: at the level
        role = original.texture_role(None)
        source = ImageFile(_attachment(file, attached[role])) if role in attached else None
        materials = tuple(source_material(file, name, attached.get(original.texture_role(k)))
                          for k, name in enumerate(orig.materials)) if orig.uv is not None else ()
        read = original.vertex_reader(orig, size, level, sideband.codec.lossless)
        return MeshReader(n_vertices=len(places), vertices=read,
                          faces=orig.faces, uv=orig.uv, faces_uv=orig.faces_uv, grid=None,
                          texture=None if source is None or orig.uv is None else read_image(source.data, path),
                          colors=colors, texture_file=source if orig.uv is not None else None,
                          material=orig.material, materials=materials,
                          face_materials=orig.face_materials if materials else None)  # the resampled texture needs grid UVs: not this one
    grid = file_grid_mesh(sideband, level)
    tex = read_image(_attachment(file, attached["texture"]), path) if "texture" in attached else None
    q = sideband.quantization
    pixels = level_pixels(grid.vertex_pixels, size, level)  # in the level's image
    return MeshReader(n_vertices=len(pixels), vertices=lambda image: image.reshape(-1, 3)[pixels],
                  faces=grid.faces, uv=grid.uv, faces_uv=grid.faces_uv, grid=grid, texture=tex,
                  colors=None if colors_img is None else colors_img.reshape(size * size, -1)[grid.vertex_pixels],
                  from_codes=_built_on_first_call(lambda: closed_vertices(
                      level_groups(sideband.seams.groups, size, level), pixels, q.bbox_min, q.bbox_max, q.bits,
                      dtype)))


def check_level(sideband: Sideband, level, path) -> None:
    """GvbError unless level is one of the file's levels of detail (levels_of; level 0 needs no scan:
    every file has it)."""
    if type(level) is int and level == 0:
        return
    top, size = levels_of(sideband), sideband.image.size
    if not isinstance(level, int) or isinstance(level, bool) or not 0 <= level <= top:
        raise GvbError(f"level {level!r} is not available: this file has levels 0..{top} "
                       f"({', '.join(str(level_size(size, k)) for k in range(top + 1))} pixels a side)", path)


def _built_on_first_call(build: Callable[[], Callable]) -> Callable:
    """A function that calls build()'s, built when first called (closed_vertices' set-up: not for
    the looked-up path, which never calls it)."""
    built: list[Callable] = []

    def call(*args):
        if not built:
            built.append(build())
        return built[0](*args)

    return call


def source_material(file: GvbFile, name: str | None, attachment: str | None) -> Material:
    """One of the input's materials: its name, and its texture from the attachment named (if any)."""
    from ..formats.texture import read_image

    data = _attachment(file, attachment) if attachment is not None else None
    return Material(name=name, texture=None if data is None else read_image(data, file.path), texture_file=data)


def _attachment(file: GvbFile, name: str) -> bytes:
    data = file.attachments.get(name)
    if data is None:
        raise GvbError(f"the sideband lists attachment {name!r}, the file has none by that name", file.path)
    return data


@dataclass
class DecodedStream:
    """A streaming unpack: frames come one at a time from `items`, (t, vertices (M, 3), image
    (n, n, 3) at the level of detail, or None when iter_unpack was asked for no images), so memory
    stays bounded whatever the length."""

    sideband: Sideband
    reader: MeshReader
    frames: list[int]
    fps: float
    items: Iterator[tuple[int, np.ndarray, np.ndarray]]


def sampled_vertices(file: GvbFile, sideband: Sideband, reader: MeshReader, wanted: list[int],
                     dtype=np.float64, level: int = 0) -> Iterator[tuple[int, np.ndarray]] | None:
    """(display index, grid mesh vertices (M, 3) ``dtype``) of every frame at a level of detail (the
    reader's), looked up from the full-size samples ffmpeg decodes at the level's pixels (the level's
    grid mesh: every 2^L-th pixel)
    (gim/lookup.py: reused buffers, no float64 image, the same values as ``reader.from_codes`` of the
    decimated codes), when the file allows it: a stream codec whose samples map one by one
    to codes, every frame an I-frame in display order (no affine prediction), all of them
    wanted, the track as it is in YUV4MPEG (ffmpeg.Y4mReader). Else None."""
    codec = codec_of(sideband.codec, file.path)
    n, size = sideband.frames, sideband.image.size
    if (not isinstance(codec, StreamCodec) or not isinstance(file.track, VideoTrack) or reader.grid is None
            or sideband.temporal is not None or wanted != list(range(n)) or sideband.frame_types != "I" * n
            or tuple(sideband.coding.order) != tuple(range(n)) or codec.picture(size) != (size, size)):
        return None
    codes_of = codec.sample_codes()
    samples = None if codes_of is None else file.track.reader(codec.pix_fmt, size)
    if samples is None:
        return None
    q = sideband.quantization
    vertices = sample_vertices(level_groups_in(sideband.seams.groups, size, level),
                               reader.grid.vertex_pixels, q.bbox_min, q.bbox_max, q.bits, codes_of, size, dtype)

    def items():
        count = 0
        try:
            for buf in samples.buffers():
                if count == n:
                    break  # frames past the sideband's count are not read, as decode_sequence does
                out = vertices(np.frombuffer(buf, dtype="<u2", offset=len(Y4M_FRAME)).reshape(3, size * size))
                samples.release(buf)
                yield count, out
                count += 1
        finally:
            samples.close()
        if count != n:
            raise GvbError(f"the track has {count} frames, the sideband says {n} (truncated or damaged file)",
                           file.path)

    return items()


def iter_unpack(path, level: int = 0, frames=None, skip_b: bool = False, original_connectivity: bool = False,
                progress: Progress | None = None, images: bool = True, dtype=np.float64) -> DecodedStream:
    """unpack's options, frames decoded lazily (see DecodedStream). images: also give each frame's
    seam-closed image (False: None instead, and the grid mesh's vertices come from the decoded
    codes without the whole closed image: the same values, faster; for a stream codec's file
    without prediction, looked up from the samples: sampled_vertices). dtype: of the grid mesh's
    vertices without images (float32: what an npz holds; looked up: cast once per sample value, from
    the codes: cast per frame); the other paths give float64."""
    file, sideband = open_packed(path)
    check_level(sideband, level, path)
    wanted, fps = select_frames(sideband, frames, skip_b, path)
    codes = None  # a frame codec's frames: decoding starts now (its forked child, while the mesh is set up)
    if not isinstance(codec_of(sideband.codec, path), StreamCodec):
        codes = decode_codes(file, sideband, wanted, level)
    reader = mesh_reader(file, sideband, level, original_connectivity, dtype)
    looked_up = None if images or codes is not None else \
        sampled_vertices(file, sideband, reader, wanted, dtype, level)
    if looked_up is not None:
        items = ((t, vertices, None) for t, vertices in _counted(looked_up, sideband, wanted, progress))
    elif images or reader.from_codes is None:
        items = ((t, reader.vertices(image), image if images else None)
                 for t, image in decode_images(file, sideband, wanted, progress, level, codes))
    else:
        codes = decode_codes(file, sideband, wanted, level) if codes is None else codes
        items = ((t, reader.from_codes(c), None) for t, c in _counted(codes, sideband, wanted, progress))
    return DecodedStream(sideband=sideband, reader=reader, frames=wanted, fps=fps, items=items)


def unpack(path, level: int = 0, frames=None, skip_b: bool = False, original_connectivity: bool = False,
           keep_images: bool = False, progress: Progress | None = None) -> Decoded:
    """Decode a packed file into a mesh sequence.

    level: level of detail L (every 2^L-th row and column: 257 -> 129 -> 65; the wavelet coder
    decodes it from its coarse bands alone, see decode_codes); frames: "A:B[:STEP]",
    a slice or indices (only what they need is read and decoded); skip_b: only I and P frames;
    original_connectivity: the input's own vertices and faces (if packed with keep_connectivity).
    """
    stream = iter_unpack(path, level, frames, skip_b, original_connectivity, progress, images=keep_images)
    positions, images = [], []
    for _, vertices, image in stream.items:
        positions.append(vertices)
        if keep_images:
            images.append(image)
    r = stream.reader
    return Decoded(positions=np.stack(positions), faces=r.faces, uv=r.uv, faces_uv=r.faces_uv, fps=stream.fps,
                   frames=stream.frames, sideband=stream.sideband, grid=r.grid, texture=r.texture, colors=r.colors,
                   images=np.stack(images) if keep_images else None, texture_file=r.texture_file,
                   material=r.material, materials=r.materials, face_materials=r.face_materials)
