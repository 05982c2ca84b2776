"""Small procedural animations the project makes itself: for the demo, the tests and samples/."""

from __future__ import annotations

import numpy as np
import trimesh

from .animation import Animation


def deforming_sphere(frames: int = 16, subdivisions: int = 3) -> Animation:
    """Closed genus-0 surface: an icosphere that grows a bump and wobbles. (T, 642, 3) at 3 subdivisions."""
    base = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(base.vertices, dtype=np.float64)
    t = np.arange(frames)[:, None] / max(frames, 1)
    bump = np.exp(-8 * np.sum((v - [0, 0, 1]) ** 2, axis=1))[None, :]
    radius = 1 + 0.5 * bump * np.sin(np.pi * t) + 0.08 * np.sin(3 * v[None, :, 0] + 2 * np.pi * t)
    pos = v[None] * radius[..., None]
    pos[..., 0] *= 1.3  # an ellipsoid, so the surface is not too symmetric
    return Animation(np.asarray(base.faces, dtype=np.int64), pos, 30.0, "sample:sphere")


def bending_torus(frames: int = 16, major: int = 48, minor: int = 16, thickness: float = 0.35) -> Animation:
    """Closed genus-1 surface: a torus of radius 1 and tube radius `thickness` that bends like a taco
    and breathes (a thin one, like a limb closed into a ring, is the case one square chart stretches
    most). (T, major*minor, 3)."""
    base = trimesh.creation.torus(1.0, thickness, major_sections=major, minor_sections=minor)
    v = np.asarray(base.vertices, dtype=np.float64)
    out = []
    for k in range(frames):
        phase = np.sin(2 * np.pi * k / max(frames, 1))
        bend = 0.4 * phase * v[:, 0] ** 2
        p = v.copy()
        p[:, 2] += bend
        p[:, 1] *= 1 + 0.15 * phase
        out.append(p)
    return Animation(np.asarray(base.faces, dtype=np.int64), np.stack(out), 30.0, "sample:torus")


def waving_sheet(frames: int = 16, n: int = 24) -> Animation:
    """Open surface with one boundary loop: a square sheet with a travelling wave. (T, n*n, 3)."""
    r, c = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    grid = np.arange(n * n).reshape(n, n)
    a, b, d = grid[:-1, :-1].ravel(), grid[:-1, 1:].ravel(), grid[1:, :-1].ravel()
    e = grid[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, d], 1)]).astype(np.int64)
    pos = []
    for k in range(frames):
        z = 0.15 * np.sin(2 * np.pi * (c.ravel() * 1.5 - k / max(frames, 1))) * r.ravel()
        pos.append(np.stack([c.ravel() * 1.6, r.ravel(), z], axis=1))
    return Animation(faces, np.stack(pos), 30.0, "sample:sheet")


def textured_sheet(frames: int = 16, n: int = 24, texture_side: int = 128) -> Animation:
    """The waving sheet with texture coordinates (u, v) = its rest-pose (x / 1.6, y), a texture
    whose red and green are u and v with a blue checkerboard of 8 x 8 squares, and vertex
    colours (u, v, 0.5)."""
    anim = waving_sheet(frames, n)
    uv = anim.positions[0][:, :2] / [1.6, 1.0]
    y, x = np.mgrid[0:texture_side, 0:texture_side]
    u, v = (x + 0.5) / texture_side, 1 - (y + 0.5) / texture_side  # row 0 is the top: v = 1
    checker = ((np.floor(u * 8) + np.floor(v * 8)) % 2) * 255
    texture = np.rint(np.stack([u * 255, v * 255, checker], axis=2)).astype(np.uint8)
    colors = np.column_stack([uv, np.full(len(uv), 0.5)])
    return Animation(anim.faces, anim.positions, anim.fps, "sample:textured-sheet", uv=uv, faces_uv=anim.faces,
                     texture=texture, colors=colors)


def moving_parts(meshes: list[trimesh.Trimesh], frames: int = 4) -> Animation:
    """One animation of several separate parts (a multi-chart test input): part k is turned,
    scaled and moved its own way each frame, the parts laid out on a grid 7 wide, 3 units apart."""
    faces, positions, base = [], [], 0
    for k, m in enumerate(meshes):
        vertices = np.asarray(m.vertices, dtype=np.float64)
        frame = []
        for t in range(frames):
            a = 0.2 * t * (1 + k % 3)
            rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            frame.append(vertices @ rot.T * (1 + 0.05 * t) + [3.0 * (k % 7) + 0.1 * t, 3.0 * (k // 7), 0])
        faces.append(np.asarray(m.faces) + base)
        positions.append(np.stack(frame))
        base += len(vertices)
    return Animation(faces=np.concatenate(faces).astype(np.int64), positions=np.concatenate(positions, axis=1))


def torus_geometry_image(n: int, phase: float = 0.0) -> np.ndarray:
    """A smooth geometry image without a mesh behind it: a bumpy torus sampled on an n x n grid, as
    16-bit codes (n, n, 3) float64 (for the image codecs' tests and benchmarks)."""
    u = np.linspace(0.0, 2 * np.pi, n)
    U, V = np.meshgrid(u, u, indexing="ij")
    r = 0.4 + 0.05 * np.sin(2 * U + phase) + 0.02 * np.sin(11 * U + phase) * np.cos(7 * V)
    xyz = np.stack([(1 + r * np.cos(V)) * np.cos(U), (1 + r * np.cos(V)) * np.sin(U),
                    r * np.sin(V) + 0.1 * np.sin(3 * U + phase)], axis=-1)
    return np.rint((xyz + 1.5) / 3.0 * 65535.0)


SAMPLES = {"sphere": deforming_sphere, "torus": bending_torus, "sheet": waving_sheet}


# A figure of capsules (name: end a, end b, radius, parent bone, joint = a), metres; the left forearm ends on
# the hip, so the surface has one handle (genus 1), as a person with a hand on the hip does.
_BONES = {
    "torso": ((0, 0, 0.95), (0, 0, 1.45), 0.17, None),
    "neck": ((0, 0, 1.45), (0, 0, 1.6), 0.05, "torso"),
    "head": ((0, 0, 1.6), (0, 0, 1.7), 0.11, "neck"),
    "lupper": ((0.22, 0, 1.4), (0.42, 0, 1.18), 0.045, "torso"),
    "lfore": ((0.42, 0, 1.18), (0.2, 0, 1.0), 0.04, "lupper"),
    "rupper": ((-0.22, 0, 1.4), (-0.45, 0, 1.25), 0.045, "torso"),
    "rfore": ((-0.45, 0, 1.25), (-0.62, 0, 1.1), 0.04, "rupper"),
    "lthigh": ((0.1, 0, 0.92), (0.11, 0, 0.5), 0.07, None),
    "lshin": ((0.11, 0, 0.5), (0.12, 0, 0.08), 0.05, "lthigh"),
    "rthigh": ((-0.1, 0, 0.92), (-0.11, 0, 0.5), 0.07, None),
    "rshin": ((-0.11, 0, 0.5), (-0.12, 0, 0.08), 0.05, "rthigh"),
}


def _rotation(axis: int, angle: float) -> np.ndarray:
    """(3, 3) rotation by angle (radians) about coordinate axis 0, 1 or 2."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _figure_pose(phase: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each bone's rigid map (R (3, 3), t (3,)) at a walk phase in radians: legs swing, the right arm
    waves, the torso twists and the body bobs; the left arm stays on the hip."""
    local = {"torso": _rotation(2, 0.25 * np.sin(phase)), "neck": _rotation(0, 0.2 * np.sin(2 * phase)),
             "rupper": _rotation(1, -0.9 + 0.7 * np.sin(phase)), "rfore": _rotation(1, -0.8 - 0.6 * np.sin(2 * phase)),
             "lthigh": _rotation(0, 0.5 * np.sin(phase)), "rthigh": _rotation(0, -0.5 * np.sin(phase)),
             "lshin": _rotation(0, -0.4 * max(0.0, np.sin(phase + 1))),
             "rshin": _rotation(0, -0.4 * max(0.0, -np.sin(phase + 1)))}
    bob = np.array([0, 0, 0.03 * np.cos(2 * phase)])
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, (a, _, _, parent) in _BONES.items():  # parents come first
        pr, pt = out[parent] if parent else (np.eye(3), bob)
        rot = local.get(name, np.eye(3))
        joint = np.asarray(a, dtype=np.float64)
        out[name] = (pr @ rot, pr @ (joint - rot @ joint) + pt)  # turn about the joint, then the parent's map
    return out


def limbed_figure(frames: int = 16, resolution: int = 64) -> Animation:
    """Closed genus-1 walking figure with long limbs (a hand on the hip makes the handle): the
    marching-cubes surface of smoothly joined capsules on a grid `resolution` cells high, skinned
    to its bones (smooth weights from the distance to each bone). About 3.3k vertices at 64, 15.8k
    at 142. (T, V, 3) metres."""
    import igl

    names = list(_BONES)
    ends = np.array([[_BONES[k][0], _BONES[k][1]] for k in names], dtype=np.float64)  # (B, 2, 3)
    radii = np.array([_BONES[k][2] for k in names])
    lo, hi = np.array([-0.8, -0.3, 0.0]), np.array([0.8, 0.3, 1.85])
    n = np.ceil((hi - lo) / (hi - lo).max() * resolution).astype(int)
    z, y, x = np.meshgrid(*(np.linspace(lo[i], hi[i], n[i]) for i in (2, 1, 0)), indexing="ij")
    grid = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)

    def bone_distances(p: np.ndarray) -> np.ndarray:  # (P, B) distance to each capsule's surface
        ab = ends[:, 1] - ends[:, 0]
        t = np.clip(np.einsum("pbk,bk->pb", p[:, None] - ends[None, :, 0], ab) / (ab * ab).sum(1), 0, 1)
        return np.linalg.norm(p[:, None] - ends[None, :, 0] - t[..., None] * ab, axis=2) - radii

    dist = bone_distances(grid)
    field = dist[:, 0]
    for b in range(1, len(names)):  # polynomial smooth minimum: rounded joints
        h = np.clip(0.5 + 0.5 * (dist[:, b] - field) / 0.06, 0, 1)
        field = dist[:, b] * (1 - h) + field * h - 0.06 * h * (1 - h)
    verts, faces, _ = igl.marching_cubes(field, grid, int(n[0]), int(n[1]), int(n[2]), 0.0)
    mesh = trimesh.Trimesh(verts, faces, process=True)
    trimesh.smoothing.filter_taubin(mesh, iterations=10)
    rest = np.asarray(mesh.vertices, dtype=np.float64)
    near = bone_distances(rest)
    weights = np.exp(-(near - near.min(axis=1, keepdims=True)) / 0.015)
    weights /= weights.sum(axis=1, keepdims=True)
    out = []
    for k in range(frames):
        pose = _figure_pose(2 * np.pi * k / max(frames, 1))
        moved = np.stack([rest @ pose[name][0].T + pose[name][1] for name in names], axis=1)  # (V, B, 3)
        out.append(np.einsum("vb,vbk->vk", weights, moved))
    return Animation(np.asarray(mesh.faces, dtype=np.int64), np.stack(out), 30.0, "sample:figure")


def rigid_then_soft(frames: int = 32, subdivisions: int = 3, seed: int = 0) -> Animation:
    """An ellipsoid (an icosphere stretched 1.6 x 1 x 0.7) that first turns and moves as a rigid body
    (the first half of the frames: an affine map predicts each frame from the last), then deforms
    softly with noise (the second half: twelve bumps whose heights wander at random from frame to
    frame), as when a clip of rigid or articulated motion is followed by a soft body with the same
    connectivity. (T, 642, 3) at 3 subdivisions."""
    base = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(base.vertices, dtype=np.float64) * [1.6, 1.0, 0.7]
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(12, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    near = (((v / np.linalg.norm(v, axis=1, keepdims=True))[:, None] - centres[None]) ** 2).sum(2)
    bumps = np.exp(-6 * near)  # (V, 12): smooth, one about each centre
    half, out = frames // 2, []
    heights = np.zeros(len(centres))
    for k in range(frames):
        if k < half:
            turn = _rotation(2, 0.6 * k / max(half, 1)) @ _rotation(0, 0.2 * np.sin(np.pi * k / max(half, 1)))
            out.append(v @ turn.T + [0.3 * k / max(half, 1), 0.0, 0.0])
        else:
            heights = 0.7 * heights + 0.12 * rng.normal(size=len(centres))
            out.append(out[half - 1] * (1 + bumps @ heights)[:, None])
    return Animation(np.asarray(base.faces, dtype=np.int64), np.stack(out), 30.0, "sample:rigid-then-soft")
