"""Surface distance between an original and a reconstructed mesh: points sampled on one surface
(seeded), their distance to the other (pymeshlab), both ways."""

from __future__ import annotations

import numpy as np


def surface_samples(verts: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(V' + n, 3) points of the surface (verts (V, 3), faces (F, 3)): its V' vertices that faces
    use, then n points uniform by area on its triangles (trimesh.sample.sample_surface, seeded: the
    same points at every call). MeshLab's Hausdorff filter samples so too, vertices and Monte Carlo
    faces, but its generator's state goes on from call to call in a process, so that gvb compare's
    figures changed with --jobs and with the runs measured before."""
    import trimesh

    verts = np.asarray(verts, np.float64)
    inside, _ = trimesh.sample.sample_surface(trimesh.Trimesh(verts, faces, process=False), n, seed=seed)
    return np.concatenate([verts[np.unique(faces)], inside])


def one_sided_rms(src_verts: np.ndarray, src_faces: np.ndarray, dst_verts: np.ndarray, dst_faces: np.ndarray,
                  samples: int) -> tuple[float, float]:
    """(RMS, max) distance from the source surface's vertices and `samples` points on its faces
    (surface_samples) to the target surface (pymeshlab's point-to-triangle distance)."""
    import pymeshlab

    dst_verts, points = np.asarray(dst_verts, np.float64), surface_samples(src_verts, src_faces, samples)
    both = np.concatenate([dst_verts, points])
    reach = 2 * float(np.linalg.norm(np.ptp(both, axis=0))) + 1.0  # beyond every distance: no sample left out
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(dst_verts, np.asarray(dst_faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(points))
    ms.compute_scalar_by_distance_from_another_mesh_per_vertex(measuremesh=1, refmesh=0, signeddist=False,
                                                                maxdist=pymeshlab.PureValue(reach))
    d = np.asarray(ms.mesh(1).vertex_scalar_array(), dtype=np.float64)
    return float(np.sqrt(np.mean(d ** 2))), float(d.max())


def surface_distance(orig_verts: np.ndarray, orig_faces: np.ndarray, rec_verts: np.ndarray, rec_faces: np.ndarray,
                     samples: int | None = None) -> dict:
    """Symmetric surface distance of one frame, relative to the original's bounding-box diagonal.

    Inputs: (V, 3) / (F, 3) original, (M, 3) / (G, 3) reconstruction.
    Returns rms and hausdorff in model units, rms_rel and hausdorff_rel (fractions of the diagonal)
    and psnr = 20 log10(diagonal / rms) in dB. The RMS is the larger of the two one-sided RMS
    distances (as in the paper and Khodakovsky et al.).
    """
    n = samples or max(20000, 2 * (len(orig_faces) + len(rec_faces)))
    ab = one_sided_rms(orig_verts, orig_faces, rec_verts, rec_faces, n)
    ba = one_sided_rms(rec_verts, rec_faces, orig_verts, orig_faces, n)
    diag = float(np.linalg.norm(np.ptp(orig_verts[np.unique(orig_faces)], axis=0)))
    rms, hd = max(ab[0], ba[0]), max(ab[1], ba[1])
    return {"rms": rms, "hausdorff": hd, "rms_rel": rms / diag, "hausdorff_rel": hd / diag,
            "psnr": float(20 * np.log10(diag / rms)) if rms > 0 else float("inf"), "diagonal": diag}


def kg_error(original: np.ndarray, decoded: np.ndarray) -> float:
    """Karni & Gotsman's animation error in percent, on the original connectivity.

    Inputs: (T, V, 3) original and decoded positions, vertex for vertex.
    Returns 100 * ||A - A'||_F / ||A - E(A)||_F, where E(A) puts each frame's centroid at
    every vertex of that frame.
    """
    a, b = np.asarray(original, np.float64), np.asarray(decoded, np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"kg_error needs two (T, V, 3) arrays of one shape, not {a.shape} and {b.shape}")
    spread = np.linalg.norm(a - a.mean(axis=1, keepdims=True))
    if spread == 0:
        raise ValueError("kg_error is undefined when every frame collapses to its centroid")
    return float(100 * np.linalg.norm(a - b) / spread)
