"""Codec presets: TOML files in geovideo_bridge/presets/ (also reachable as presets/ at the repo root)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from .errors import GvbError

PRESET_DIR = Path(__file__).with_name("presets")


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def load_preset(name_or_path: str) -> dict:
    """The preset dict {codec, lossless, bits, <codec>: {options}} by name or from a .toml path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PRESET_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise GvbError(f"unknown preset '{name_or_path}' (known: {', '.join(preset_names())})")
    try:
        preset = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise GvbError(f"cannot read preset: {err}", path) from None
    if "codec" not in preset:
        raise GvbError("preset has no 'codec' key", path)
    preset.setdefault("name", path.stem)
    return preset
