"""The whole chain, one module per job: pack (animation -> chart -> geometry images -> coded
track + sideband in one .mkv), rate (the --bpv search), unpack (and back), frames (frame
selection), info (`gvb info`).

Names load lazily from their modules, so `gvb unpack` does not import the chart and repair
stages that only pack needs."""

from __future__ import annotations

import sys
import types

_HOMES = {
    **dict.fromkeys(("non_b_frames", "parse_frames", "select_frames", "selected_rate"), "frames"),
    **dict.fromkeys(("bits_per_vertex", "file_info", "frame_rates"), "info"),
    **dict.fromkeys(("PackResult", "image_size", "make_sideband", "one_part", "pack", "prepare_input",
                     "sidecar_path"), "pack"),
    **dict.fromkeys(("quality_knob", "search_rate"), "rate"),
    **dict.fromkeys(("Decoded", "DecodedStream", "MeshReader", "decode_codes", "decode_images", "iter_unpack",
                     "levels_of", "mesh_reader", "open_packed", "read_header", "unpack"), "unpack"),
}
__all__ = sorted(_HOMES)


class _Package(types.ModuleType):
    """The import system sets a module as an attribute of its package when it loads it: pack and
    unpack stay the functions of those names (as when this file imported them eagerly)."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and _HOMES.get(name) == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    if name in _HOMES:
        from importlib import import_module

        return getattr(import_module(f".{_HOMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
