"""geovideo-bridge: animated meshes as geometry videos in Matroska files.

The Python API is the command line's:

    import geovideo_bridge as gvb
    anim = gvb.load_animation("walk.glb")              # faces (F, 3), positions (T, V, 3), fps
    gvb.pack(anim, "walk.mkv", preset="wavelet", overrides={"bpv": 4})
    clip = gvb.unpack("walk.mkv", level=1, frames="0:60:2")
    clip.faces, clip.positions, clip.uv, clip.fps     # (F, 3), (T', M, 3), (U, 2), float

Names load lazily, so `import geovideo_bridge` stays cheap.
"""

from __future__ import annotations

__all__ = ["load_animation", "write_animation", "pack", "unpack", "iter_unpack", "file_info", "Animation"]

_HOMES = {"load_animation": "formats", "write_animation": "formats", "pack": "pipeline", "unpack": "pipeline",
          "iter_unpack": "pipeline", "file_info": "pipeline", "Animation": "animation"}


def __getattr__(name: str):
    if name in _HOMES:
        from importlib import import_module

        return getattr(import_module(f".{_HOMES[name]}", __name__), name)
    raise AttributeError(f"module 'geovideo_bridge' has no attribute {name!r}")
