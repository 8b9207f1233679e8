"""Procedural surface textures for the object library.

Multi-view RGB reconstruction needs surface detail, so textured objects carry a MuJoCo *cube*
texture: MuJoCo maps it by object-space direction, which works on any mesh or primitive without
UV coordinates. A texture here is a (6*size, size, 3) uint8 image: six square faces stacked
vertically in MuJoCo's order (+x, -x, +y, -y, +z, -z). Patterns are isotropic on purpose so they
look plausible on every face.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

TextureStyle = Literal["speckle", "print", "grain", "ticks", "stripes", "matte"]
STYLES: tuple[str, ...] = ("speckle", "print", "grain", "ticks", "stripes", "matte")


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> NDArray[np.float64]:
    """Value noise in [-1, 1]: a random ``cells``² grid bilinearly upsampled to ``size``²."""
    g = rng.uniform(-1.0, 1.0, (cells + 1, cells + 1))
    t = np.linspace(0, cells, size, endpoint=False)
    i = t.astype(int)
    f = t - i
    top = g[i][:, i] * (1 - f)[None, :] + g[i][:, i + 1] * f[None, :]
    bot = g[i + 1][:, i] * (1 - f)[None, :] + g[i + 1][:, i + 1] * f[None, :]
    return top * (1 - f)[:, None] + bot * f[:, None]


def _face(
    style: str, rgb: NDArray[np.float64], rng: np.random.Generator, size: int
) -> NDArray[np.float64]:
    base = np.broadcast_to(rgb, (size, size, 3)).copy()
    if style == "matte":
        shade = 0.06 * _smooth_noise(rng, size, 4)
        return base * (1 + shade[..., None])
    if style == "speckle":  # fruit skin: soft blotches plus dark pores
        shade = 0.18 * _smooth_noise(rng, size, 4) + 0.08 * _smooth_noise(rng, size, 16)
        out = base * (1 + shade[..., None])
        pores = rng.random((size, size)) < 0.02
        out[pores] *= 0.6
        return out
    if style == "grain":  # wood / cardboard: stretched noise
        n = _smooth_noise(rng, size, 8)
        streak = np.sin(np.linspace(0, 14 * np.pi, size)[None, :] + 3 * n)
        return base * (1 + 0.12 * streak[..., None] + 0.05 * n[..., None])
    if style == "ticks":  # ruler: graduation lines along one axis
        out = base * (1 + 0.04 * _smooth_noise(rng, size, 8))[..., None]
        step = max(size // 16, 2)
        for j, col in enumerate(range(0, size, step)):
            length = size // 2 if j % 5 == 0 else size // 4
            out[:length, col] = 0.1
        return out
    if style == "stripes":  # cans, tape: bands of a darker and a lighter shade
        n_bands = int(rng.integers(2, 5))
        bands = (np.floor(np.linspace(0, n_bands, size, endpoint=False)) % 2)[:, None]
        out = base * (0.75 + 0.35 * bands)[..., None]
        return out * (1 + 0.05 * _smooth_noise(rng, size, 8))[..., None]
    if style == "print":  # printed packaging: coloured blocks and text-like dashes
        out = base * (1 + 0.05 * _smooth_noise(rng, size, 6))[..., None]
        for _ in range(int(rng.integers(2, 5))):
            x0, y0 = rng.integers(0, size - 4, 2)
            w, h = rng.integers(size // 8, size // 2, 2)
            out[y0 : y0 + h, x0 : x0 + w] = rng.uniform(0.05, 0.95, 3)
        for _ in range(int(rng.integers(4, 10))):
            y = int(rng.integers(0, size))
            x0 = int(rng.integers(0, size // 2))
            x1 = x0 + int(rng.integers(size // 8, size // 2))
            out[y, x0:x1:2] = 0.05
        return out
    raise ValueError(f"unknown texture style {style!r}; known: {', '.join(STYLES)}")


def cube_texture(
    style: str, rgb: tuple[float, float, float], rng: np.random.Generator, size: int = 64
) -> NDArray[np.uint8]:
    """A (6*size, size, 3) uint8 cube texture of ``style`` around base colour ``rgb`` (0..1)."""
    if size < 8:
        raise ValueError(f"texture size must be >= 8, got {size}")
    colour = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    faces = [_face(style, colour, rng, size) for _ in range(6)]
    return (np.clip(np.concatenate(faces, axis=0), 0.0, 1.0) * 255).astype(np.uint8)
