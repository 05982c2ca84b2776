"""The fast decode path gives the same bits as the plain one: dequantization and seam closing on the
gathered pixels, predictions in place, payloads decoded ahead on threads, npz frames written as they
come; and `gvb unpack` imports none of the heavy libraries it does not use."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from geovideo_bridge.coding.predict import CENTRE, FrameSpec, apply_affine, dequantize_affine, predict, to_unit
from geovideo_bridge.coding.sequence import decoded_ahead
from geovideo_bridge.formats.frames import FrameStream
from geovideo_bridge.formats.npz import write_npz
from geovideo_bridge.gim.gridmesh import grid_mesh
from geovideo_bridge.gim.quantize import dequantize
from geovideo_bridge.gim.seams import closed_vertices, seam_closer
from geovideo_bridge.pipeline import iter_unpack

SIZE = 17


def planar(image: np.ndarray) -> np.ndarray:
    """The same (N, N, 3) values with the channels as planes in memory."""
    return np.ascontiguousarray(image.transpose(2, 0, 1)).transpose(1, 2, 0)


def test_closed_vertices_are_the_closed_image_at_the_mesh_pixels():
    rng = np.random.default_rng(1)
    top_row = list(range(1, SIZE - 1))
    groups = [[p, p + SIZE * (SIZE - 1)] for p in top_row]  # top and bottom rows mate
    groups.append([0, SIZE - 1, SIZE * (SIZE - 1), SIZE * SIZE - 1])  # the four corners
    mesh = grid_mesh(SIZE, groups)
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 3.0, 2.5])
    codes = rng.uniform(-50, 65600, (SIZE, SIZE, 3))  # some outside 0..65535: clipped
    want = seam_closer(groups)(dequantize(np.clip(codes, 0, 65535), lo, hi, 16)).reshape(-1, 3)[mesh.vertex_pixels]
    read = closed_vertices(groups, mesh.vertex_pixels, lo, hi, 16)
    for layout in (codes, planar(codes), codes[:, :, :]):
        assert np.array_equal(read(layout), want)
    as32 = closed_vertices(groups, mesh.vertex_pixels, lo, hi, 16, np.float32)(planar(codes))
    assert as32.dtype == np.float32 and as32.flags.c_contiguous and np.array_equal(as32, want.astype(np.float32))
    assert np.array_equal(closed_vertices([], mesh.vertex_pixels, lo, hi, 16)(codes),
                          dequantize(np.clip(codes, 0, 65535), lo, hi, 16).reshape(-1, 3)[mesh.vertex_pixels])


def reference_affine(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """apply_affine as it was written first: the expression the in-place version must match."""
    u = to_unit(ref)
    out = np.empty_like(u)
    for i in range(3):
        out[..., i] = ((a[i, 0] * u[..., 0] + a[i, 1] * u[..., 1]) + a[i, 2] * u[..., 2]) + a[i, 3]
    return out * CENTRE + CENTRE


def test_in_place_predictions_have_the_same_bits_in_any_layout():
    rng = np.random.default_rng(2)
    refs = {0: rng.uniform(0, 65535, (SIZE, SIZE, 3)), 2: planar(rng.uniform(0, 65535, (SIZE, SIZE, 3)))}
    q = [[int(x) for x in rng.integers(-900, 900, 12)] for _ in range(2)]
    a = [dequantize_affine(m, 11) for m in q]
    for ref in (refs[0], refs[2]):
        assert np.array_equal(apply_affine(a[0], ref), reference_affine(a[0], ref))
    w = 0.5
    b = w * reference_affine(a[0], refs[0]) + (1 - w) * reference_affine(a[1], refs[2])
    assert np.array_equal(predict(FrameSpec(1, "B", (0, 2)), refs, q, 11), b)


def test_decoded_ahead_keeps_the_order_and_raises_at_the_failing_frame():
    calls = []

    def load(k):
        def run():
            calls.append(k)
            if k == 5:
                raise ValueError("frame 5 is damaged")
            return np.full(3, k)
        return run

    got = []
    with pytest.raises(ValueError, match="frame 5"):
        for index, value in decoded_ahead(((k, load(k)) for k in range(9)), needed={0, 1, 2, 4, 5, 6}):
            got.append((index, None if value is None else int(value[0])))
    assert got == [(0, 0), (1, 1), (2, 2), (3, None), (4, 4)]
    assert 3 not in calls  # not needed: never decoded


def test_npz_frames_written_as_they_come_are_the_saved_array(tmp_path):
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(5, 40, 3))
    faces = rng.integers(0, 40, (30, 3))
    uv = rng.uniform(size=(40, 2))
    whole = write_npz(tmp_path / "whole.npz", faces, positions, uv, faces, 24.0)
    streamed = write_npz(tmp_path / "streamed.npz", faces, FrameStream(iter(positions), 5, 40), uv, faces, 24.0)
    planar = np.ascontiguousarray(positions.transpose(0, 2, 1)).transpose(0, 2, 1)  # frames in channel planes
    transposed = write_npz(tmp_path / "planar.npz", faces, FrameStream(iter(planar), 5, 40), uv, faces, 24.0)
    np.savez(tmp_path / "savez.npz", positions=positions.astype(np.float32), faces=faces.astype(np.int32),
             fps=np.float64(24.0), uv=uv.astype(np.float32), faces_uv=faces.astype(np.int32))
    members = []
    for path in (whole, streamed, transposed, tmp_path / "savez.npz"):
        with zipfile.ZipFile(path) as z:
            members.append([(i.filename, i.file_size, z.read(i)) for i in z.infolist()])
    assert members[0] == members[1] == members[2] == members[3]


def test_unpack_without_images_gives_the_same_vertices(tiny):
    for preset in ("ffv1-lossless", "wavelet"):
        for level in (0, 1):
            plain = [v for _, v, _ in iter_unpack(tiny[preset], level=level).items]
            fast = iter_unpack(tiny[preset], level=level, images=False)
            got = [(v, image) for _, v, image in fast.items]
            assert all(image is None for _, image in got)
            assert all(np.array_equal(a, b) for a, (b, _) in zip(plain, got, strict=True))


def test_gvb_unpack_to_npz_imports_none_of_the_heavy_libraries(tiny, tmp_path):
    code = ("import sys; from geovideo_bridge.cli import main; "
            f"main(['unpack', {str(tiny['wavelet'])!r}, '-o', {str(tmp_path / 'o.npz')!r}, '--format', 'npz', '-q']); "
            "print(sorted(m for m in ('scipy', 'trimesh', 'PIL', 'matplotlib', 'dask', 'pyvista', 'av') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
