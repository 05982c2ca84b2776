"""glTF animations: channels, the sampled timeline, keyframe interpolation and node transforms.

Times are in seconds. Quaternions are (x, y, z, w) as glTF stores them.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import floor

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .gltfdoc import Gltf, read_accessor

WIDTH = {"translation": 3, "rotation": 4, "scale": 3}
MAX_FRAMES = 1_000_000


@dataclass
class Channel:
    """One animated property: node index, path ("translation", "rotation", "scale", "weights"),
    key times (K,) strictly increasing, values (K, w) or (3K, w) for CUBICSPLINE
    (in-tangent, value, out-tangent per key) and the interpolation name."""

    node: int
    path: str
    times: np.ndarray
    values: np.ndarray
    interpolation: str


def pick_animation(g: Gltf, name: str | None) -> int | None:
    """Index of the animation called `name` (or numbered so), the first when name is None;
    None when the file has no animations and none was asked for."""
    anims = g.items("animations")
    names = [a.get("name") if isinstance(a, dict) and isinstance(a.get("name"), str) else f"#{i}"
             for i, a in enumerate(anims)]
    if name is None:
        return 0 if anims else None
    if not anims:
        raise g.fail(f"has no animations (asked for --animation {name!r})")
    if name in names:
        return names.index(name)
    if name.lstrip("#").isdigit() and int(name.lstrip("#")) < len(anims):
        return int(name.lstrip("#"))
    raise g.fail(f"no animation named {name!r} (has: {', '.join(map(repr, names))})")


def read_channels(g: Gltf, index: int, n_targets: dict[int, int]) -> list[Channel]:
    """The node channels of animation `index`. n_targets[node] is the morph target count of each
    mesh node in the scene (for "weights" channels). Channels without a node (extensions) and
    weights of nodes outside the scene are skipped."""
    anim = g.item("animations", index, "animations")
    samplers = anim.get("samplers", [])
    if not isinstance(samplers, list) or not isinstance(anim.get("channels", []), list):
        raise g.fail(f"animation {index}: samplers and channels must be arrays")
    out = []
    for c, channel in enumerate(anim.get("channels", [])):
        where = f"animation {index} channel {c}"
        target = channel.get("target") if isinstance(channel, dict) else None
        if not isinstance(target, dict):
            raise g.fail(f"{where} has no target")
        node, path = target.get("node"), target.get("path")
        if node is None:
            continue
        g.item("nodes", node, where)
        if path not in (*WIDTH, "weights"):
            raise g.fail(f"{where}: unknown target path {path!r}")
        if path == "weights" and node not in n_targets:
            continue  # morphs a mesh outside the scene
        if not isinstance(channel.get("sampler"), int) or not 0 <= channel["sampler"] < len(samplers):
            raise g.fail(f"{where} refers to sampler {channel.get('sampler')!r}, but the "
                         f"animation has {len(samplers)}")
        sampler = samplers[channel["sampler"]]
        if not isinstance(sampler, dict):
            raise g.fail(f"{where}: sampler must be an object")
        interp = sampler.get("interpolation", "LINEAR")
        if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
            raise g.fail(f"{where}: unknown interpolation {interp!r}")
        times = read_accessor(g, sampler.get("input"), f"{where} input")
        values = read_accessor(g, sampler.get("output"), f"{where} output")
        width = WIDTH.get(path) or n_targets.get(node, 0)
        if path == "weights" and width == 0:
            raise g.fail(f"{where} animates weights of node {node}, whose mesh has no morph "
                         "targets")
        out.append(_channel(g, node, path, times, values, interp, width, where))
    return out


def _channel(g: Gltf, node: int, path: str, times: np.ndarray, values: np.ndarray, interp: str,
             width: int, where: str) -> Channel:
    if times.shape[1] != 1 or len(times) == 0:
        raise g.fail(f"{where}: input must be a non-empty list of scalar times")
    times = times[:, 0]
    if not np.isfinite(times).all() or np.any(np.diff(times) <= 0):
        raise g.fail(f"{where}: key times must be finite and strictly increasing")
    per_key = 3 if interp == "CUBICSPLINE" else 1
    if values.size != len(times) * per_key * width:
        raise g.fail(f"{where}: output has {values.size} numbers, expected {len(times)} keys x "
                     f"{per_key * width}")
    values = values.reshape(len(times) * per_key, width)
    if not np.isfinite(values).all():
        raise g.fail(f"{where}: output has NaN or inf values")
    if path == "rotation" and not np.linalg.norm(values[per_key // 2::per_key], axis=1).all():
        raise g.fail(f"{where}: a rotation key is the zero quaternion")
    return Channel(node, path, times, values, interp)


def timeline(g: Gltf, channels: list[Channel], fps: float) -> np.ndarray:
    """Sample times (T,) = k / fps for k = 0 .. floor(duration * fps), duration the last key time
    of any channel (a key within 1 ppm of a frame counts as on it)."""
    duration = max([float(c.times[-1]) for c in channels] + [0.0])
    n = floor(duration * fps * (1 + 1e-6)) + 1
    if n > MAX_FRAMES:
        raise g.fail(f"animation lasts {duration:g} s: {n} frames at {fps:g} fps is too many")
    return np.arange(n) / fps


def channel_at(channel: Channel, t: np.ndarray) -> np.ndarray:
    """The channel's value at times t (T,) -> (T, w); held constant before the first key and
    after the last. Rotations come out as unit quaternions."""
    times, vals, interp = channel.times, channel.values, channel.interpolation
    rotation = channel.path == "rotation"
    n = len(times)
    key = vals[1::3] if interp == "CUBICSPLINE" else vals
    tol = 1e-6 * max(1.0, float(times[-1]))
    i = np.clip(np.searchsorted(times, t + tol, side="right") - 1, 0, n - 1)
    if interp == "STEP" or n == 1:
        out = key[i]
    elif interp == "LINEAR" and rotation:
        return Slerp(times, Rotation.from_quat(key))(np.clip(t, times[0], times[-1])).as_quat()
    else:
        j = np.minimum(i + 1, n - 1)
        dt = np.where(j > i, times[j] - times[i], 1.0)
        s = np.clip((t - times[i]) / dt, 0.0, 1.0)[:, None]
        if interp == "LINEAR":
            out = key[i] * (1 - s) + key[j] * s
        else:  # cubic Hermite spline, tangents scaled by the key interval
            b, a = vals[2::3][i] * dt[:, None], vals[0::3][j] * dt[:, None]
            s2, s3 = s * s, s * s * s
            out = ((2 * s3 - 3 * s2 + 1) * key[i] + (s3 - 2 * s2 + s) * b
                   + (-2 * s3 + 3 * s2) * key[j] + (s3 - s2) * a)
    if rotation:
        out = out / np.linalg.norm(out, axis=1, keepdims=True)
    return out


def trs_matrices(translation: np.ndarray, rotation: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Node matrices T * R * S: translation (T, 3), rotation (T, 4) xyzw, scale (T, 3) -> (T, 4, 4)."""
    m = np.zeros((len(translation), 4, 4))
    m[:, :3, :3] = Rotation.from_quat(rotation).as_matrix() * scale[:, None, :]
    m[:, :3, 3] = translation
    m[:, 3, 3] = 1.0
    return m
