"""Pictures of meshes: pyvista offscreen (OpenGL through EGL/OSMesa), matplotlib's Agg as the fallback."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

BASE_COLOUR = (0.78, 0.80, 0.84)
PROBE = ("import pyvista as pv; p = pv.Plotter(off_screen=True, window_size=(64, 64)); "
         "p.add_mesh(pv.Sphere()); assert p.screenshot(return_img=True).std() > 0")


@dataclass(frozen=True)
class View:
    """A camera looking at focus from focus + distance * direction (unit), with up (unit) on screen."""

    focus: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    distance: float


def view_of(verts: np.ndarray) -> View:
    """A side view of verts (V, 3): along the box's thinnest axis, a little from above, its middle axis up."""
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    thin, middle, long = np.argsort(hi - lo)
    eye = np.eye(3)
    direction = eye[thin] + 0.45 * eye[long] + 0.3 * eye[middle]
    # 30 degree view angle: the diagonal fills about half of the picture
    return View(focus=(lo + hi) / 2, direction=direction / np.linalg.norm(direction), up=eye[middle],
                distance=1.9 * float(np.linalg.norm(hi - lo)))


def prefer_egl() -> None:
    """With no X display, have VTK open an EGL window directly (it would try X first and warn)."""
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


@functools.cache
def opengl_works() -> bool:
    """Whether pyvista can render offscreen here (tried in a child process: a broken GL may crash)."""
    prefer_egl()
    try:
        return subprocess.run([sys.executable, "-c", PROBE], capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def render(verts: np.ndarray, faces: np.ndarray, view: View, scalars: np.ndarray | None = None,
           cmap: str = "viridis", clim: tuple[float, float] = (1e-3, 1.0), size: tuple[int, int] = (480, 400),
           backend: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 picture of the mesh (verts (V, 3), faces (F, 3)), grey or coloured by per-vertex
    scalars (V,) on cmap over clim (log scale, clim[0] > 0); backend "pyvista", "matplotlib" or None
    (pyvista where OpenGL works)."""
    backend = backend or ("pyvista" if opengl_works() else "matplotlib")
    draw = {"pyvista": render_pyvista, "matplotlib": render_matplotlib}[backend]
    if scalars is not None:
        scalars = np.clip(np.asarray(scalars, np.float64), *clim)
    return draw(np.asarray(verts, np.float64), np.asarray(faces, np.int64), view, scalars, cmap, clim, size)


def render_pyvista(verts, faces, view: View, scalars, cmap, clim, size) -> np.ndarray:
    prefer_egl()
    import pyvista as pv
    import vtk

    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_ERROR)  # not its warning that there is no X display

    mesh = pv.PolyData(verts, np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
    p = pv.Plotter(off_screen=True, window_size=size)
    try:
        p.set_background("white")
        if scalars is None:
            p.add_mesh(mesh, color=BASE_COLOUR, smooth_shading=True, specular=0.2)
        else:
            p.add_mesh(mesh, scalars=scalars, cmap=cmap, clim=clim, log_scale=True, show_scalar_bar=False,
                       smooth_shading=True)
        p.camera.focal_point = view.focus
        p.camera.position = view.focus + view.distance * view.direction
        p.camera.up = view.up
        p.camera.view_angle = 30.0
        return np.asarray(p.screenshot(return_img=True))[..., :3].copy()
    finally:
        p.close()


def render_matplotlib(verts, faces, view: View, scalars, cmap, clim, size) -> np.ndarray:
    """The slow fallback: a flat-shaded Poly3DCollection drawn by Agg."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .plots import new_figure

    up = int(np.argmax(view.up))
    roll = [(up + 1) % 3, (up + 2) % 3, up]  # a cyclic permutation putting the up axis on z
    v, d = verts[:, roll], view.direction[roll]
    tri = v[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    light = 0.35 + 0.65 * np.abs(normals @ d)
    if scalars is None:
        base = np.tile(BASE_COLOUR, (len(faces), 1))
    else:
        base = colormaps[cmap](LogNorm(*clim, clip=True)(scalars[faces].mean(axis=1)))[:, :3]
    fig = new_figure(size[0] / 100, size[1] / 100)
    fig.set_dpi(100)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(tri, facecolors=base * light[:, None], linewidths=0))
    centre, half = view.focus[roll], 0.5 * np.ptp(v, axis=0).max()
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
           zlim=(centre[2] - half, centre[2] + half))
    ax.set_box_aspect((1, 1, 1))
    elev, azim = np.degrees(np.arcsin(np.clip(d[2], -1, 1))), np.degrees(np.arctan2(d[1], d[0]))
    ax.view_init(elev=float(elev), azim=float(azim))
    ax.set_axis_off()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
