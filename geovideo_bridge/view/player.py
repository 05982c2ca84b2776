"""`gvb view`: a packed file as one self-contained HTML page that plays it with WebGL2.

The page carries the decoded frames as 16-bit codes, (T, n, n, 3) little-endian uint16 in base64,
which the page uploads as an RGB16UI texture array (one layer per frame); its vertex shader
dequantizes them with the file's bounding box. Nothing is fetched when the page opens.
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

import numpy as np

from ..atomic import AtomicOutput
from ..gim.levels import level_size
from ..gim.quantize import quantize

BUDGET = 40_000_000  # bytes: the automatic level of detail keeps the page under this
META_MARK, FRAMES_MARK = "__GVB_META__", "__GVB_FRAMES__"
META_ALLOWANCE = 300  # bytes of the metadata JSON but the name and the frame indices, at most


@dataclass
class Page:
    """A built page: html (str), the level and image side n it shows, the file's frame indices."""

    html: str
    level: int
    size: int
    frames: list[int]

    @property
    def bytes(self) -> int:
        return len(self.html.encode())


def template() -> str:
    return files(__package__).joinpath("player.html").read_text(encoding="utf-8")


def base64_length(n_bytes: int) -> int:
    """Characters of the padded base64 of n_bytes bytes."""
    return 4 * -(-n_bytes // 3)


def page_estimate(frames: list[int], size: int, name: str = "") -> int:
    """Bytes of the page showing the file's `frames` at size x size pixels: at most META_ALLOWANCE
    more than it will have."""
    fixed = len(template().encode()) - len(META_MARK) - len(FRAMES_MARK)
    meta = META_ALLOWANCE + len(json.dumps(name).encode()) + len(json.dumps(frames, separators=(",", ":")))
    return fixed + meta + base64_length(len(frames) * size * size * 6)


def choose_level(sideband, frames: list[int], name: str = "", budget: int = BUDGET) -> int:
    """The finest level of detail whose page fits in budget bytes (the coarsest if none does), for a
    file of this sideband (container/sideband.py)."""
    from ..pipeline import levels_of

    size, top = sideband.image.size, levels_of(sideband)
    return next((k for k in range(top + 1) if page_estimate(frames, level_size(size, k), name) <= budget), top)


def frame_codes(images: np.ndarray, quantization) -> np.ndarray:
    """(T, n, n, 3) uint16 codes of seam-closed geometry images (T, n, n, 3) float64 (a level's,
    as unpack gives them); quantization: the sideband's."""
    return quantize(images, quantization.bbox_min, quantization.bbox_max, quantization.bits)


def encode_frames(codes: np.ndarray) -> str:
    """(T, n, n, 3) uint16 -> base64 of their little-endian bytes, frames then rows first."""
    return base64.b64encode(np.ascontiguousarray(codes, dtype="<u2").tobytes()).decode("ascii")


def decode_frames(text: str, size: int) -> np.ndarray:
    """The inverse of encode_frames: (T, n, n, 3) uint16."""
    return np.frombuffer(base64.b64decode(text), dtype="<u2").reshape(-1, size, size, 3)


def render(meta: dict, codes: np.ndarray) -> str:
    """The page for meta (name, size, level, frames, fps, bpv, bits, bbox_min, bbox_max) and codes."""
    head, rest = template().split(META_MARK)
    middle, tail = rest.split(FRAMES_MARK)
    # "</" inside a script element would end it: JSON allows "<\/" for the same text
    return head + json.dumps(meta, separators=(",", ":")).replace("</", "<\\/") + middle + encode_frames(codes) + tail


def build_page(path, level: int | None = None, frames=None, budget: int = BUDGET) -> Page:
    """The player page of a packed file: `frames` "A:B[:STEP]" (default all); `level` of detail
    (default the finest whose page fits in budget bytes, see choose_level)."""
    from ..pipeline import bits_per_vertex, parse_frames, read_header, unpack

    sideband = read_header(path)
    if level is None:
        level = choose_level(sideband, parse_frames(frames, sideband.frames, path), Path(path).name, budget)
    decoded = unpack(path, level=level, frames=frames, keep_images=True)
    q = decoded.sideband.quantization
    codes = frame_codes(decoded.images, q)
    meta = {"name": Path(path).name, "size": int(codes.shape[1]), "level": level, "frames": decoded.frames,
            "fps": float(decoded.fps), "bpv": bits_per_vertex(os.path.getsize(path), decoded.sideband),
            "bits": int(q.bits), "bbox_min": [float(x) for x in q.bbox_min],
            "bbox_max": [float(x) for x in q.bbox_max]}
    return Page(html=render(meta, codes), level=level, size=int(codes.shape[1]), frames=decoded.frames)


def write_page(page: Page, out_path) -> None:
    """Write the page at out_path atomically (nothing there unless complete)."""
    with AtomicOutput(out_path, suffix=".html") as tmp:
        Path(tmp).write_text(page.html, encoding="utf-8")
