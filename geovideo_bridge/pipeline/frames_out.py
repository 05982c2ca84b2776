"""`gvb frames`: a packed file's geometry images as an image sequence, for an encoder outside gvb.

One image per frame in DIR, ``frame_00000.png`` ..., RGB = X, Y, Z: the 16-bit codes (png16,
tiff16; the decoded codes before seams are closed, as the track holds them) or the seam-closed
positions in model units (exr-half, exr-float). Beside them ``sideband.json``: the readable
sideband (``to_json``) of the sequence written, which `gvb mux` reads back: every frame an
I-frame, the codec "external"; at a level of detail the image side, seams and cut-nodes of that
level. A ``"gvb_frames"`` entry says what was written (format, files, the source frames, the
source file's codec). The attachments (texture, colours, original connectivity) are written beside
them under their own names (at a level > 0 only the texture, which does not depend on the side).

``residual``: the paper's residual channel instead, what gvb's affine I/P/B coder codes: files in
coding (= track) order, I-frames as their codes, P/B frames as the frame minus its affine
prediction from the decoded references (+ 32768 in the 16-bit formats, signed code units in EXR),
and the sideband keeps the file's frame types, coding order, references and affine maps (plus the
maps as 3 x 4 matrices in ``"gvb_frames"``). For a lossless file these are exactly the encoder's
residuals; for a lossy one, the decoded residuals.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..atomic import atomic_dir, refuse_overwrite
from ..coding import CODECS
from ..coding.codec import RESIDUAL_OFFSET
from ..coding.predict import FrameSpec, dequantize_affine, predict
from ..coding.sequence import affine_regions, reference_maps
from ..container.sideband import (Codec as CodecPart, Coding, CutNode, Image, Seams, Sideband, check, json_bytes,
                                  to_json)
from ..errors import GvbError
from ..formats.images import IMAGE_FORMATS, frame_name, write_image
from ..gim.levels import level_groups, level_pixels, level_size
from .frames import select_frames
from .unpack import check_level, decode_codes, decode_images, open_packed

SIDEBAND_FILE = "sideband.json"
EXTERNAL = CodecPart(name="external", lossless=True, preset="external")


def level_sideband(sb: Sideband, level: int) -> Sideband:
    """The sideband of the level-L images: their side, the seam mates and cut-nodes on their grid;
    the attachments that depend on the side (colours, original connectivity) left out."""
    if level == 0:
        return sb
    size = sb.image.size
    groups = tuple(tuple(g) for g in level_groups(sb.seams.groups, size, level))
    nodes = tuple(CutNode(pixels=tuple(level_pixels(n.pixels, size, level).tolist())) for n in sb.cut_nodes)
    return dataclasses.replace(sb, image=Image(size=level_size(size, level)), seams=Seams(groups=groups),
                               cut_nodes=nodes, attachments={k: v for k, v in sb.attachments.items() if k == "texture"})


def intra_sideband(sb: Sideband, frames: list[int], fps: float) -> Sideband:
    """The sideband of the chosen frames as a sequence of I-frames at ``fps`` (each image whole:
    no temporal transform left)."""
    n = len(frames)
    return dataclasses.replace(sb, codec=EXTERNAL, frames=n, fps=fps, frame_types="I" * n, temporal=None,
                               coding=Coding(order=tuple(range(n)), affine_bits=sb.coding.affine_bits,
                                             references=((),) * n, transforms=((),) * n))


def residual_payloads(file, sb: Sideband):
    """(display index, payload (N, N, 3) float64 code units) in coding order: an I-frame's codes, a
    P/B frame's codes minus its affine prediction from the reconstructed references (signed).
    Holds only the frames a later one still needs."""
    order, types, coding = sb.coding.order, sb.frame_types, sb.coding
    position = {f: k for k, f in enumerate(order)}
    last = {}
    for k, f in enumerate(order):
        for r in coding.references[f]:
            last[r] = k
    have: dict[int, np.ndarray] = {}
    regions = affine_regions(sb)
    k = 0
    for t, codes in decode_codes(file, sb):
        have[t] = codes
        while k < len(order) and order[k] in have:
            f = order[k]
            payload = have[f]
            if types[f] != "I":
                spec = FrameSpec(f, types[f], tuple(coding.references[f]))
                payload = have[f] - np.rint(predict(spec, have, reference_maps(sb, f), coding.affine_bits, regions))
            yield f, payload
            for old in [i for i in have if position[i] <= k and last.get(i, -1) <= k]:
                del have[old]
            k += 1


def _affine_maps(sb: Sideband) -> dict[str, list]:
    """Display index -> the 3 x 4 affine map of each reference (on normalized codes, coding/predict.py),
    as floats; with one map per chart (sideband coding.affine "chart"), each reference's list of
    maps: the frame's, then chart by chart."""
    bits, per_chart = sb.coding.affine_bits, sb.coding.affine == "chart"

    def floats(q: list[int]):
        maps = [dequantize_affine(q[12 * j:12 * (j + 1)], bits).tolist() for j in range(len(q) // 12)]
        return maps if per_chart else maps[0]

    return {str(f): [floats(q) for q in reference_maps(sb, f)] for f in range(sb.frames) if sb.coding.references[f]}


def _pixels(payload: np.ndarray, fmt: str, offset: int, top: int, name: str, path) -> np.ndarray:
    if IMAGE_FORMATS[fmt][1] != "uint16":
        return payload
    stored = np.rint(payload) + offset
    if stored.min() < 0 or stored.max() > top:
        raise GvbError(f"{name}: a sample ({int(stored.min())} .. {int(stored.max())}) does not fit 16 bits", path)
    return stored.astype(np.uint16)


def write_frames(path, out_dir, fmt: str = "png16", level: int = 0, frames=None, residual: bool = False,
                 force: bool = False, progress=None) -> dict:
    """Write the image sequence and sideband.json of a packed file into ``out_dir`` (atomically:
    older frame_* files there that this run does not write are removed). Returns the
    ``"gvb_frames"`` entry: {"format", "residual", "level", "frames" (source display indices, in
    file order), "files", "offset", "source_codec"}."""
    if fmt not in IMAGE_FORMATS:
        raise GvbError(f"--format {fmt!r} is not one of {', '.join(IMAGE_FORMATS)}", path)
    out_dir = Path(out_dir)
    refuse_overwrite(out_dir, force, "frame_*")
    if not force and (out_dir / SIDEBAND_FILE).exists():
        raise GvbError("already exists (use --force to overwrite)", out_dir / SIDEBAND_FILE)
    file, sb = open_packed(path)
    if residual and (level != 0 or frames is not None):
        raise GvbError("--residual writes the whole sequence at level 0 (what gvb's encoder codes); "
                       "leave out --level and --frames", path)
    check_level(sb, level, path)
    positions = fmt.startswith("exr") and not residual
    if residual:
        items = residual_payloads(file, sb)
        wanted, out_sb = list(sb.coding.order), dataclasses.replace(sb, codec=EXTERNAL)
    else:
        wanted, fps = select_frames(sb, frames, False, path)
        items = decode_images(file, sb, wanted, level=level) if positions else decode_codes(file, sb, wanted, level)
        out_sb = level_sideband(intra_sideband(sb, wanted, fps), level)
    check(out_sb, path, CODECS)
    top = (1 << 16) - 1
    names, kinds = [], sb.frame_types
    with atomic_dir(out_dir, "frame_*") as tmp:
        for k, (t, image) in enumerate(items):
            name = frame_name(k, fmt)
            offset = RESIDUAL_OFFSET if residual and kinds[t] != "I" else 0
            if not positions and not residual:
                image = np.clip(image, 0, (1 << sb.quantization.bits) - 1)
            write_image(tmp / name, _pixels(image, fmt, offset, top, name, path), fmt)
            names.append(name)
            if progress:
                progress(k + 1, len(wanted))
        entry = {"format": fmt, "residual": residual, "level": level, "frames": wanted, "files": names,
                 "offset": RESIDUAL_OFFSET if residual and IMAGE_FORMATS[fmt][1] == "uint16" else 0,
                 "content": "positions" if positions else ("residuals" if residual else "codes"),
                 "source_codec": dataclasses.asdict(sb.codec)}
        if residual:
            entry["affine_maps"] = _affine_maps(sb)
        for role, name in out_sb.attachments.items():
            if Path(name).name != name or name.startswith("frame_") or name == SIDEBAND_FILE:
                raise GvbError(f"attachment name {name!r} cannot be a file beside the frames", path)
            if name not in file.attachments:
                raise GvbError(f"the sideband lists attachment {name!r}, the file has none by that name", path)
            (tmp / name).write_bytes(file.attachments[name])
        (tmp / SIDEBAND_FILE).write_bytes(json_bytes({**to_json(out_sb), "gvb_frames": entry}, path))
    return entry
