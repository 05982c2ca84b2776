"""USD input and output (usd-core): UsdGeom.Mesh prims with time-sampled points.

Reading merges every mesh of the stage (in world space) and samples it at fps; writing puts one
mesh /Root/Mesh with points at time codes 0 .. T-1 and timeCodesPerSecond = fps.
"""

from __future__ import annotations

import re
from contextlib import ExitStack
from math import floor
from pathlib import Path
from typing import Callable

import numpy as np
from pxr import Ar, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from ..animation import Animation, Material
from ..atomic import AtomicOutput
from ..errors import GvbError
from .glbwrite import tiled
from .parts import Part, merge_parts
from .texture import ImageFile, image_file, read_image
from .validate import check_faces, check_positions

MAX_FRAMES = 1_000_000


def _usd_message(err: Exception) -> str:
    """The first quoted diagnostic of a Tf.ErrorException, on one line."""
    found = re.search(r" : '(.*?)'\s*(?:\n\s*Error in |\Z)", str(err), re.DOTALL)
    text = found.group(1) if found else str(err)
    return " ".join(text.split())[:160]


# ---------------------------------------------------------------- reading

def polygon_corners(counts: np.ndarray, n_indices: int, path: object) -> np.ndarray:
    """Fan triangulation of polygons with `counts` corners: (F, 3) positions in faceVertexIndices."""
    if (counts < 3).any() or counts.sum() != n_indices:
        raise GvbError(f"faceVertexCounts (sum {int(counts.sum())}, smallest "
                       f"{int(counts.min()) if len(counts) else 0}) do not match "
                       f"{n_indices} faceVertexIndices", path)
    start = np.repeat(np.cumsum(counts) - counts, counts - 2)
    k = np.arange(len(start)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
    return np.stack([start, start + k + 1, start + k + 2], axis=1)


def _texcoords(mesh: UsdGeom.Mesh, faces: np.ndarray, corners: np.ndarray, time: Usd.TimeCode,
               path: object) -> tuple[np.ndarray | None, np.ndarray | None]:
    """uv (U, 2) and faces_uv (F, 3) from the `st` primvar (or the first texCoord2f one)."""
    api = UsdGeom.PrimvarsAPI(mesh)
    primvar = api.GetPrimvar("st")
    if not primvar or not primvar.HasValue():
        primvar = next((p for p in api.GetPrimvarsWithValues()
                        if p.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray), None)
    if primvar is None:
        return None, None
    values = primvar.Get(time)
    uv = np.asarray(values, np.float64).reshape(-1, 2) if values is not None else np.zeros((0, 2))
    indices = np.asarray(primvar.GetIndices(time), np.int64) if primvar.IsIndexed() else None
    interp = primvar.GetInterpolation()
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        faces_uv = faces
    elif interp == UsdGeom.Tokens.faceVarying:
        faces_uv = corners
    else:
        return None, None
    if indices is not None and len(faces_uv):
        if faces_uv.max() >= len(indices):
            raise GvbError(f"{mesh.GetPath()}: primvar {primvar.GetPrimvarName()} has "
                           f"{len(indices)} indices, too few for {interp} interpolation", path)
        faces_uv = indices[faces_uv]
    if len(faces_uv) and (faces_uv.min() < 0 or faces_uv.max() >= len(uv)):
        raise GvbError(f"{mesh.GetPath()}: primvar {primvar.GetPrimvarName()} has too few "
                       f"values for {interp} interpolation", path)
    return uv, faces_uv


def _colors(mesh: UsdGeom.Mesh, n_points: int, time: Usd.TimeCode) -> np.ndarray | None:
    """Per-vertex displayColor (with displayOpacity as alpha when per-vertex too), or None."""
    def per_vertex(primvar: UsdGeom.Primvar, width: int) -> np.ndarray | None:
        if not primvar or primvar.GetInterpolation() not in (UsdGeom.Tokens.vertex,
                                                             UsdGeom.Tokens.varying):
            return None
        values = primvar.ComputeFlattened(time)
        arr = np.asarray(values, np.float64).reshape(-1, width) if values is not None else None
        return arr if arr is not None and len(arr) == n_points else None

    rgb = per_vertex(mesh.GetDisplayColorPrimvar(), 3)
    if rgb is None:
        return None
    alpha = per_vertex(mesh.GetDisplayOpacityPrimvar(), 1)
    return np.clip(rgb if alpha is None else np.hstack([rgb, alpha]), 0.0, 1.0)


def _texture_asset(material: UsdShade.Material) -> str | None:
    """Resolved path of the UsdUVTexture feeding the material's UsdPreviewSurface diffuseColor."""
    if not material:
        return None
    shader = material.ComputeSurfaceSource()[0]
    diffuse = shader.GetInput("diffuseColor") if shader else None
    if not diffuse:
        return None
    for source in diffuse.GetConnectedSources()[0]:
        texture = UsdShade.Shader(source.source.GetPrim())
        file_input = texture.GetInput("file") if texture.GetShaderId() == "UsdUVTexture" else None
        asset = file_input.Get() if file_input else None
        if asset is not None and asset.resolvedPath:
            return asset.resolvedPath
    return None


def _bound(prim: Usd.Prim) -> tuple[str | None, str | None]:
    """(name, texture path) of the material bound to prim; (None, None) without one."""
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    return (material.GetPrim().GetName(), _texture_asset(material)) if material else (None, None)


def _face_materials(mesh: UsdGeom.Mesh, counts: np.ndarray) -> tuple[tuple, np.ndarray | None]:
    """The (name, texture path) pairs of the mesh's materialBind GeomSubsets (and the mesh's own
    binding, for faces in none) and each triangle's index into them; ((), None) without subsets."""
    subsets = UsdShade.MaterialBindingAPI(mesh.GetPrim()).GetMaterialBindSubsets()
    if not subsets:
        return (), None
    polygon = np.full(len(counts), -1, np.int64)
    pairs = []
    for subset in subsets:
        indices = np.asarray(subset.GetIndicesAttr().Get() or [], np.int64)
        indices = indices[(indices >= 0) & (indices < len(counts))]
        pairs.append(_bound(subset.GetPrim()))
        polygon[indices] = len(pairs) - 1
    if (polygon < 0).any():
        pairs.append(_bound(mesh.GetPrim()))
        polygon[polygon < 0] = len(pairs) - 1
    return tuple(pairs), np.repeat(polygon, counts - 2)


def _read_asset(resolved: str, path: object) -> bytes:
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        raise GvbError(f"cannot open texture {resolved}", path)
    return bytes(memoryview(asset.GetBuffer())[:asset.GetSize()])


def sample_codes(samples: list[float], tcps: float, fps: float | None,
                 path: object) -> tuple[np.ndarray, float]:
    """Time codes (T,) from the first to the last points sample, and the fps they play at.

    fps None: one frame per smallest sample step (fps = timeCodesPerSecond / step).
    """
    if not (np.isfinite(tcps) and tcps > 0):
        raise GvbError(f"timeCodesPerSecond must be a positive number, got {tcps:g}", path)
    first, last = samples[0], samples[-1]
    step = min(np.diff(samples)) if len(samples) > 1 else 1.0
    rate = tcps / step if fps is None else float(fps)
    step = tcps / rate
    n = floor((last - first) / step * (1 + 1e-9)) + 1
    if n > MAX_FRAMES:
        raise GvbError(f"{n} frames at {rate:g} fps is too many", path)
    return first + np.arange(n) * step, rate


def _mesh_part(mesh: UsdGeom.Mesh, codes: np.ndarray, path: object) -> Part:
    """One mesh's triangles and world-space points at every time code."""
    where = f"{mesh.GetPath()}"
    t0 = Usd.TimeCode(float(codes[0]))
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t0) or [], np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t0) or [], np.int64)
    corners = polygon_corners(counts, len(indices), f"{path}: {where}")
    faces = indices[corners]
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        faces, corners = faces[:, ::-1], corners[:, ::-1]
    points_attr = mesh.GetPointsAttr()
    xformable = UsdGeom.Xformable(mesh)
    frames = []
    for code in codes:
        time = Usd.TimeCode(float(code))
        pts = np.asarray(points_attr.Get(time) or [], np.float64).reshape(-1, 3)
        if frames and len(pts) != len(frames[0]):
            raise GvbError(f"{where}: {len(pts)} points at time code {code:g}, {len(frames[0])} "
                           f"at {codes[0]:g}; the vertex count must not change", path)
        m = np.asarray(xformable.ComputeLocalToWorldTransform(time))  # row vectors: p @ m
        with np.errstate(invalid="ignore", over="ignore"):  # check_positions names NaN / inf
            frames.append(pts @ m[:3, :3] + m[3, :3])
    positions = np.stack(frames)
    faces = check_faces(faces, positions.shape[1], f"{path}: {where}")
    uv, faces_uv = _texcoords(mesh, faces, corners, t0, path)
    groups, face_groups = _face_materials(mesh, counts) if uv is not None else ((), None)
    name, texture = _bound(mesh.GetPrim()) if uv is not None and face_groups is None else (None, None)
    return Part(faces, positions, uv, faces_uv, _colors(mesh, positions.shape[1], t0), texture, name,
                groups, face_groups)


def read_usd(path: str | Path, fps: float | None = None,
             progress: Callable[[int, int], None] | None = None) -> Animation:
    """Read a .usd/.usda/.usdc/.usdz stage: all UsdGeom.Mesh prims merged, in world space.

    Frames run from the first to the last time sample of the meshes' points, one per smallest
    sample step (fps = timeCodesPerSecond / step) or at `fps` when given (interpolated by USD).
    uv from the `st` primvar (v up, as USD stores it), texture from the UsdPreviewSurface's
    UsdUVTexture file (each materialBind GeomSubset's: materials and face_materials), colors
    from per-vertex displayColor.
    """
    path = Path(path)
    if not path.exists():
        raise GvbError("does not exist", path)
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as e:
        raise GvbError(f"cannot open USD file ({_usd_message(e)})", path) from None
    if stage is None:
        raise GvbError("cannot open USD file", path)
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise GvbError("has no mesh (UsdGeom.Mesh prim)", path)
    samples = sorted({t for m in meshes for t in m.GetPointsAttr().GetTimeSamples()})
    if not samples:
        raise GvbError("has no time-sampled points (a static mesh, or a UsdSkel animation, "
                       "which gvb does not evaluate)", path)
    codes, rate = sample_codes(samples, stage.GetTimeCodesPerSecond(), fps, path)
    parts = []
    for i, mesh in enumerate(meshes):
        try:
            parts.append(_mesh_part(mesh, codes, path))
        except (TypeError, ValueError) as e:  # an attribute holding a value of another type
            text = (str(e).strip().splitlines() or [""])[0][:100]
            raise GvbError(f"{mesh.GetPath()}: malformed mesh data ({type(e).__name__}: {text})",
                           path) from None
        if progress is not None:
            progress(i + 1, len(meshes))
    merged = merge_parts(parts)
    check_positions(merged.positions, path)
    one = _material(None, merged.texture, path)
    return Animation(faces=merged.faces, positions=merged.positions, fps=rate, source=str(path),
                     uv=merged.uv, faces_uv=merged.faces_uv, texture=one.texture, colors=merged.colors,
                     texture_file=one.texture_file,
                     materials=tuple(_material(name, asset, path) for name, asset in merged.groups),
                     face_materials=merged.face_groups)


def _material(name: str | None, asset: str | None, path: object) -> Material:
    """A Material named `name` with the texture file at the resolved path `asset` (if any)."""
    encoded = _read_asset(asset, path) if asset is not None else None
    return Material(name=name, texture=read_image(encoded, asset) if encoded is not None else None,
                    texture_file=encoded)


# ---------------------------------------------------------------- writing

def _preview_material(stage: Usd.Stage, prim: Usd.Prim, texture_file: str | None, name: str | None = None,
                      wrap_mode: str = "clamp") -> None:
    """Bind to prim a UsdPreviewSurface whose diffuseColor reads `texture_file` through the st
    primvar (None: no texture; wrap_mode "clamp" or "repeat"); the material prim is /Root/NAME
    (made a valid identifier; default Material)."""
    path = f"/Root/{Tf.MakeValidIdentifier(name) if name else 'Material'}"
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    if texture_file is not None:
        reader = UsdShade.Shader.Define(stage, f"{path}/stReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        image = UsdShade.Shader.Define(stage, f"{path}/Texture")
        image.CreateIdAttr("UsdUVTexture")
        image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{texture_file}")
        image.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
            reader.ConnectableAPI(), "result")
        for wrap in ("wrapS", "wrapT"):
            image.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set(wrap_mode)
        rgb = image.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def _subset_materials(stage: Usd.Stage, mesh: UsdGeom.Mesh, texture_files: list[str | None],
                      names: list[str], face_materials: np.ndarray, wrap_mode: str) -> None:
    """One GeomSubset (family materialBind) per material that faces use, bound to its own
    UsdPreviewSurface (named names[k], unique identifiers) reading texture_files[k]."""
    for k, (name, texture_file) in enumerate(zip(names, texture_files)):
        faces = np.flatnonzero(face_materials == k)
        if len(faces):
            subset = UsdGeom.Subset.CreateGeomSubset(mesh, f"material_{k}", UsdGeom.Tokens.face,
                                                     Vt.IntArray.FromNumpy(faces.astype(np.int32)),
                                                     "materialBind", UsdGeom.Tokens.partition)
            _preview_material(stage, subset.GetPrim(), texture_file, name, wrap_mode)


def build_stage(faces: np.ndarray, positions: np.ndarray, uv: np.ndarray | None,
                faces_uv: np.ndarray | None, fps: float, texture_file: str | None = None,
                colors: np.ndarray | None = None,
                progress: Callable[[int, int], None] | None = None, material: str | None = None,
                surfaces: list | None = None, face_materials: np.ndarray | None = None) -> Usd.Stage:
    """An in-memory stage with /Root/Mesh: points and extent at time codes 0 .. T-1 (float32),
    triangles, `st` (faceVarying, indexed; v up) when uv is given, displayColor when colors
    are, and a UsdPreviewSurface (named `material`) reading texture_file (beside the USD file) when given;
    surfaces: several materials, (name, texture file or None) each, with face_materials (F,):
    one GeomSubset each, bound to its own UsdPreviewSurface, instead. Textures repeat where uv
    leaves [0, 1] (tiled), else clamp."""
    n_frames = positions.shape[0]
    wrap_mode = "repeat" if tiled(uv) else "clamp"
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(n_frames - 1)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Root").GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Mesh")
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel().astype(np.int32)))
    points, extent = mesh.CreatePointsAttr(), mesh.CreateExtentAttr()
    for t in range(n_frames):
        p = np.ascontiguousarray(positions[t], np.float32)
        points.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(t))
        extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([p.min(axis=0), p.max(axis=0)])),
                   Usd.TimeCode(t))
        if progress is not None:
            progress(t + 1, n_frames)
    if uv is not None:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv, np.float32)))
        st.SetIndices(Vt.IntArray.FromNumpy(faces_uv.ravel().astype(np.int32)))
    if colors is not None:
        rgb = np.ascontiguousarray(colors[:, :3], np.float32)
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(Vt.Vec3fArray.FromNumpy(rgb))
        if colors.shape[1] == 4:
            mesh.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.vertex).Set(
                Vt.FloatArray.FromNumpy(np.ascontiguousarray(colors[:, 3], np.float32)))
    if surfaces is not None:
        names = [name or f"Material_{k}" for k, (name, _) in enumerate(surfaces)]
        names = [n if names.index(n) == k else f"{n}_{k}" for k, n in enumerate(names)]
        _subset_materials(stage, mesh, [f for _, f in surfaces], names, face_materials, wrap_mode)
    elif texture_file is not None:
        _preview_material(stage, mesh.GetPrim(), texture_file, material, wrap_mode)
    return stage


def write_usd(out: Path, faces: np.ndarray, positions: np.ndarray, uv: np.ndarray | None,
              faces_uv: np.ndarray | None, fps: float, texture: np.ndarray | ImageFile | None = None,
              colors: np.ndarray | None = None,
              progress: Callable[[int, int], None] | None = None, material: str | None = None,
              surfaces: list | None = None, face_materials: np.ndarray | None = None) -> list[Path]:
    """Write `out` (.usd binary crate, .usdc, or .usda text) and, with a texture, OUT_STEM.png
    (or .jpg: an ImageFile is written as it is) beside it; surfaces: several materials,
    (name, texture or None) each, with face_materials (F,), instead: OUT_STEM_K.png is material
    K's texture. Returns the written paths (the USD file first)."""
    suffix = out.suffix.lower()
    if suffix not in (".usd", ".usda", ".usdc"):
        raise GvbError("USD output must end in .usd, .usda or .usdc", out)
    several = surfaces is not None
    images = [image_file(tex) if tex is not None else None
              for _, tex in (surfaces if several else [(material, texture)])]
    files = [None if image is None else out.with_name(f"{out.stem}{f'_{k}' if several else ''}{image.suffix}")
             for k, image in enumerate(images)]
    named = [(name, None if f is None else f.name) for (name, _), f in zip(surfaces, files)] if several else None
    stage = build_stage(faces, positions, uv, faces_uv, fps, None if several or files[0] is None else files[0].name,
                        colors, progress, material, named, face_materials)
    written = [(f, image) for f, image in zip(files, images) if f is not None]
    with ExitStack() as outputs:  # the USD file is renamed into place first, then the images
        for f, image in written:
            Path(outputs.enter_context(AtomicOutput(f, suffix=f.suffix))).write_bytes(image.data)
        if not stage.GetRootLayer().Export(outputs.enter_context(AtomicOutput(out, suffix))):
            raise GvbError("cannot write USD file", out)
    return [out] + [f for f, _ in written]
