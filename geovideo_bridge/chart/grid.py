"""The image sizes a chart serves: side N = 2^k + 1, L levels of detail, boundary grid G = (N - 1) / 2^L.

Apart from the chart stage (plain integers, no scipy) so that the command line checks --size and
--lod-levels before a long read without importing the stage.
"""

from __future__ import annotations

import math

from ..errors import GvbError


def default_lod_levels(size: int) -> int:
    """Decimation levels L such that the coarsest level is 65 pixels wide (0 for small images)."""
    return max(0, round(math.log2((size - 1) / 64)))


def check_size(size: int) -> None:
    """GvbError unless size is 2^k + 1 and at least 9."""
    side = size - 1
    if size < 9 or side & (side - 1):
        raise GvbError(f"--size must be 2^k + 1 and at least 9 (such as 65, 129, 257, 513), not {size}")


def chart_grid(size: int, levels: int | None = None) -> int:
    """G = (N - 1) / 2^L for image side N and L levels of detail (default: 65 is the coarsest)."""
    check_size(size)
    lv = default_lod_levels(size) if levels is None else levels
    if lv < 0 or (size - 1) >> lv < 2:
        raise GvbError(f"--lod-levels {lv} is too many for --size {size}")
    return (size - 1) >> lv
