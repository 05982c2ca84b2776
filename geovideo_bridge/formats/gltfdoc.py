"""glTF 2.0 documents: the .gltf / .glb container, buffers, accessors (read with bounds checks),
and the GLB container and accessor packing used by the writer.

Every malformed file raises a one-line GvbError naming it.
"""

from __future__ import annotations

import base64
import binascii
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from ..errors import GvbError
from .validate import read_file_bytes

GLB_MAGIC = b"glTF"
JSON_CHUNK, BIN_CHUNK = 0x4E4F534A, 0x004E4942
COMPONENTS = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
READABLE_EXTENSIONS = {"KHR_mesh_quantization", "KHR_materials_unlit"}
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


@dataclass
class Gltf:
    """A parsed glTF file: the JSON document, its buffers' bytes and the file's path."""

    doc: dict
    buffers: list[bytes]
    path: Path

    def fail(self, message: str) -> GvbError:
        return GvbError(message, self.path)

    def items(self, kind: str) -> list:
        """The top-level array `kind` ("nodes", "meshes", ...), [] when absent."""
        arr = self.doc.get(kind, [])
        if not isinstance(arr, list):
            raise self.fail(f"'{kind}' must be an array")
        return arr

    def item(self, kind: str, index: object, where: str) -> dict:
        """Element `index` of the array `kind`; `where` says who refers to it, for the message."""
        arr = self.items(kind)
        one = "mesh" if kind == "meshes" else kind[:-1]
        if not is_int(index) or not 0 <= index < len(arr):
            raise self.fail(f"{where} refers to {one} {index!r}, but the file has "
                            f"{len(arr)} {kind}")
        if not isinstance(arr[index], dict):
            raise self.fail(f"{one} {index} must be an object")
        return arr[index]


def is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def get_int(obj: dict, key: str, where: str, g: Gltf, default: int | None = None) -> int:
    """A non-negative integer field of a JSON object (default when absent and one is given)."""
    value = obj.get(key, default)
    if not is_int(value) or value < 0:
        what = "is missing" if key not in obj else f"must be a non-negative integer, got {value!r}"
        raise g.fail(f"{where}: {key} {what}")
    return value


# ---------------------------------------------------------------- container

def parse_glb(data: bytes, path: Path) -> tuple[bytes, bytes | None]:
    """Split a GLB file into its JSON chunk and its BIN chunk (None when absent)."""
    if len(data) < 12:
        raise GvbError(f"truncated GLB header: {len(data)} bytes, need 12", path)
    magic, version, length = struct.unpack_from("<4sII", data)
    if magic != GLB_MAGIC:
        raise GvbError(f"not a GLB file: magic {magic!r}, expected {GLB_MAGIC!r}", path)
    if version != 2:
        raise GvbError(f"GLB version {version}, expected 2", path)
    if length != len(data):
        raise GvbError(f"GLB header says {length} bytes, file has {len(data)}", path)
    chunks, offset = [], 12
    while offset < length:
        if offset + 8 > length:
            raise GvbError(f"truncated GLB chunk header at byte {offset}", path)
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise GvbError(f"GLB chunk {len(chunks)} at byte {offset} says {size} bytes, "
                           f"only {length - offset - 8} remain", path)
        chunks.append((kind, data[offset + 8:offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != JSON_CHUNK:
        raise GvbError("the first GLB chunk is not JSON", path)
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == BIN_CHUNK else None
    return chunks[0][1], binary


def parse_json(text: bytes, path: Path) -> dict:
    """The glTF JSON document; checks asset.version 2.x and the required extensions."""
    try:
        doc = json.loads(text.decode("utf-8-sig"))
    except UnicodeDecodeError as e:
        raise GvbError(f"not a glTF file: JSON is not UTF-8 (byte {e.start})", path) from None
    except json.JSONDecodeError as e:
        raise GvbError(f"not a glTF file: invalid JSON at line {e.lineno} column {e.colno} "
                       f"({e.msg})", path) from None
    except RecursionError:
        raise GvbError("not a glTF file: JSON nested too deeply", path) from None
    asset = doc.get("asset") if isinstance(doc, dict) else None
    version = asset.get("version") if isinstance(asset, dict) else None
    if not isinstance(version, str):
        raise GvbError("not a glTF 2.0 file: no asset.version", path)
    if not version.startswith("2."):
        raise GvbError(f"glTF version {version} is not supported (need 2.x)", path)
    required = doc.get("extensionsRequired", [])
    unknown = sorted(set(map(str, required if isinstance(required, list) else [required]))
                     - READABLE_EXTENSIONS)
    if unknown:
        raise GvbError(f"requires glTF extension {', '.join(unknown)}, which gvb does not read",
                       path)
    return doc


def load_gltf(path: str | Path) -> Gltf:
    """Read a .gltf (JSON, buffers in data: URIs or files beside it) or .glb file."""
    path = Path(path)
    data = read_file_bytes(path)
    binary = None
    if data[:4] == GLB_MAGIC or path.suffix.lower() == ".glb":
        data, binary = parse_glb(data, path)
    g = Gltf(parse_json(data, path), [], path)
    g.buffers = [load_buffer(g, i, binary) for i in range(len(g.items("buffers")))]
    return g


def read_uri(g: Gltf, uri: object, where: str) -> bytes:
    """The bytes a glTF URI names: a base64 data: URI or a file relative to the glTF file."""
    if not isinstance(uri, str):
        raise g.fail(f"{where}: uri must be a string")
    if uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        if not head.endswith(";base64"):
            raise g.fail(f"{where}: only base64 data: URIs are supported")
        try:
            return base64.b64decode(payload, validate=True)
        except (binascii.Error, ValueError):
            raise g.fail(f"{where}: invalid base64 data in its data: URI") from None
    if "://" in uri:
        raise g.fail(f"{where}: external URI {uri[:60]!r} is not supported (only files beside it)")
    file = g.path.parent / unquote(uri)
    try:
        return file.read_bytes()
    except OSError as e:
        raise g.fail(f"{where}: cannot read {uri!r} ({e.strerror})") from None


def load_buffer(g: Gltf, index: int, binary: bytes | None) -> bytes:
    """Buffer `index`: the GLB BIN chunk (buffer 0 without uri) or its URI's bytes."""
    buf = g.item("buffers", index, "buffers")
    where = f"buffer {index}"
    size = get_int(buf, "byteLength", where, g)
    if "uri" in buf:
        data = read_uri(g, buf["uri"], where)
    elif index == 0 and binary is not None:
        data = binary
    else:
        raise g.fail(f"{where} has no uri and there is no GLB binary chunk for it")
    if len(data) < size:
        raise g.fail(f"{where} holds {len(data)} bytes, its byteLength says {size}")
    return data[:size]


# ---------------------------------------------------------------- accessors

def view_bytes(g: Gltf, index: object, where: str) -> tuple[bytes, int, int, int | None]:
    """(buffer bytes, offset, length, byteStride or None) of bufferView `index`, bounds-checked."""
    view = g.item("bufferViews", index, where)
    at = f"bufferView {index}"
    g.item("buffers", view.get("buffer"), at)
    buffer = g.buffers[view["buffer"]]
    offset = get_int(view, "byteOffset", at, g, 0)
    length = get_int(view, "byteLength", at, g)
    if offset + length > len(buffer):
        raise g.fail(f"{at} (bytes {offset}..{offset + length}) lies outside buffer "
                     f"{view.get('buffer')} ({len(buffer)} bytes)")
    stride = view.get("byteStride")
    if stride is not None and (not is_int(stride) or stride < 1):
        raise g.fail(f"{at}: byteStride must be a positive integer, got {stride!r}")
    return buffer, offset, length, stride


def _elements(g: Gltf, view: object, offset: int, dtype: np.dtype, width: int, count: int,
              where: str) -> np.ndarray:
    """(count, width) elements of `dtype` at `offset` in bufferView `view`, bounds-checked."""
    buffer, start, length, stride = view_bytes(g, view, where)
    size = dtype.itemsize * width
    stride = stride or size
    if stride < size:
        raise g.fail(f"{where}: byteStride {stride} is less than the element size {size}")
    need = offset + (count - 1) * stride + size if count else 0
    if need > length:
        raise g.fail(f"{where} needs bytes {offset}..{need} of bufferView {view}, "
                     f"which has {length}")
    if count == 0:
        return np.zeros((0, width), dtype)
    return np.ndarray((count, width), dtype, buffer=buffer, offset=start + offset,
                      strides=(stride, dtype.itemsize)).copy()


def read_accessor(g: Gltf, index: object, where: str) -> np.ndarray:
    """Accessor `index` as a (count, width) array: float64 for float and normalized integer
    components (in [0, 1] or [-1, 1]), int64 for other integers. Sparse accessors are applied."""
    acc = g.item("accessors", index, where)
    at = f"accessor {index} ({where})"
    ctype, kind = acc.get("componentType"), acc.get("type")
    if not is_int(ctype) or ctype not in COMPONENTS:
        raise g.fail(f"{at}: unknown componentType {ctype!r}")
    if not isinstance(kind, str) or kind not in WIDTHS:
        raise g.fail(f"{at}: unknown type {kind!r}")
    dtype, width = np.dtype(COMPONENTS[ctype]), WIDTHS[kind]
    if kind.startswith("MAT") and ctype != 5126:
        raise g.fail(f"{at}: matrices must have float components")
    count = get_int(acc, "count", at, g)
    if "bufferView" in acc:
        out = _elements(g, acc["bufferView"], get_int(acc, "byteOffset", at, g, 0), dtype, width,
                        count, at)
    else:
        out = np.zeros((count, width), dtype)
    if "sparse" in acc:
        _apply_sparse(g, acc["sparse"], out, dtype, width, at)
    if acc.get("normalized", False) and dtype.kind in "iu":
        return np.maximum(out / float(np.iinfo(dtype).max), -1.0)
    with np.errstate(invalid="ignore"):  # NaN payloads: the readers' finiteness checks name them
        return out.astype(np.float64 if dtype.kind == "f" else np.int64)


def _apply_sparse(g: Gltf, sparse: object, out: np.ndarray, dtype: np.dtype, width: int,
                  at: str) -> None:
    """Overwrite the elements of `out` listed by a sparse accessor's indices with its values."""
    if not isinstance(sparse, dict) or not all(isinstance(sparse.get(k), dict)
                                               for k in ("indices", "values")):
        raise g.fail(f"{at}: sparse needs indices and values objects")
    n = get_int(sparse, "count", f"{at} sparse", g)
    idx, val = sparse["indices"], sparse["values"]
    if idx.get("componentType") not in (5121, 5123, 5125):
        raise g.fail(f"{at}: sparse indices must be unsigned integers")
    where = f"{at} sparse indices"
    rows = _elements(g, idx.get("bufferView"), get_int(idx, "byteOffset", where, g, 0),
                     np.dtype(COMPONENTS[idx["componentType"]]), 1, n, where)[:, 0]
    if n and (rows.max() >= len(out)):
        raise g.fail(f"{where}: index {int(rows.max())} out of range ({len(out)} elements)")
    where = f"{at} sparse values"
    out[rows] = _elements(g, val.get("bufferView"), get_int(val, "byteOffset", where, g, 0),
                          dtype, width, n, where)


# ---------------------------------------------------------------- writing

class BufferBuilder:
    """Accumulates bufferViews and accessors over one binary buffer, each view 4-byte aligned."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        """Append a bufferView holding `data` (elements `stride` bytes apart, if given); returns its index."""
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        if stride is not None:
            view["byteStride"] = stride
        pad = -len(data) % 4
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int | None = None,
                 bounds: bool = False, normalized: bool = False) -> int:
        """Append an accessor of `array` ((count, width) or (count,), float32 or uint8/uint16/
        uint32; normalized: integers read as k / max) with min/max when `bounds`; returns its
        index. Tightly packed, except vertex attributes whose elements are not a multiple of 4
        bytes (uint8 / uint16 VEC3): those are padded to one, with byteStride, as glTF requires."""
        ctype = {np.dtype("float32"): 5126, np.dtype("uint8"): 5121, np.dtype("uint16"): 5123,
                 np.dtype("uint32"): 5125}[array.dtype]
        data = np.ascontiguousarray(array, array.dtype.newbyteorder("<"))
        raw, stride = data.tobytes(), None
        row = data.itemsize * (data.shape[1] if data.ndim == 2 else 1)
        if target == ARRAY_BUFFER and row % 4:
            stride = row + (-row % 4)
            padded = np.zeros((len(data), stride), np.uint8)
            padded[:, :row] = data.view(np.uint8).reshape(len(data), row)
            raw = padded.tobytes()
        acc = {"bufferView": self.view(raw, target, stride), "componentType": ctype,
               "count": int(len(array)), "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = data.reshape(len(array), -1)
            acc["min"] = [v.item() for v in flat.min(axis=0)]
            acc["max"] = [v.item() for v in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def sparse_scalars(self, count: int, rows: np.ndarray, values: np.ndarray) -> int:
        """Append a float32 SCALAR accessor of `count` zeros except values (n,) at rows (n,)
        (a sparse accessor without bufferView); returns its index."""
        acc = {"componentType": 5126, "count": int(count), "type": "SCALAR",
               "sparse": {"count": int(len(rows)),
                          "indices": {"bufferView": self.view(rows.astype("<u4").tobytes()),
                                      "componentType": 5125},
                          "values": {"bufferView": self.view(values.astype("<f4").tobytes())}}}
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    """A GLB file: 12-byte header, JSON chunk padded with spaces, BIN chunk padded with zeros."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(text) + (8 + len(binary) if binary else 0)
    out = [struct.pack("<4sII", GLB_MAGIC, 2, total), struct.pack("<II", len(text), JSON_CHUNK),
           text]
    if binary:
        out += [struct.pack("<II", len(binary), BIN_CHUNK), binary]
    return b"".join(out)
