"""Real PNG pictures of a target, of about a chosen size.

Pure and deterministic: :func:`take_picture` draws the scene (target name, step, UAV and a
seeded pattern) on top, then fills the rest of the image with seeded RGB noise. Noise does
not compress, so each noise row costs about ``3 * width + 1`` bytes of PNG, which lets the
size be tuned to within a few hundred bytes of ``size_kb`` (kB = 1000 bytes). The same
inputs give the same bytes (for a given Pillow/zlib build).

Pillow is imported when a picture is first drawn, not with this module: relays and home only
carry :class:`Picture` objects, and their node processes need not hold Pillow's pages.
"""

from __future__ import annotations

import hashlib
import io
import logging
import random
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from PIL import Image

logger = logging.getLogger(__name__)

MIN_SIZE_KB = 4.0  # below this the labelled header alone is bigger than asked
_HEADER_H = 40


@dataclass(frozen=True)
class Picture:
    """A picture and its metadata; ``sha256`` (hex) is the SHA-256 of ``data``."""

    target: str
    taken_step: int
    taken_by: str
    sha256: str
    data: bytes = field(repr=False)

    @property
    def size(self) -> int:
        return len(self.data)

    def verify(self) -> bool:
        return hashlib.sha256(self.data).hexdigest() == self.sha256


def make_picture(target: str, taken_step: int, taken_by: str, data: bytes) -> Picture:
    """A :class:`Picture` of ``data`` with its SHA-256 computed."""
    return Picture(target, taken_step, taken_by, hashlib.sha256(data).hexdigest(), bytes(data))


def take_picture(target: str, step: int, uav: str, size_kb: float, seed: int) -> Picture:
    """Photograph ``target`` at ``step`` from ``uav``: a PNG of ``size_kb`` kB (+-10 %)."""
    if size_kb < MIN_SIZE_KB:
        raise ValueError(f"size_kb must be at least {MIN_SIZE_KB}, got {size_kb}")
    goal = int(size_kb * 1000)
    digest = hashlib.sha256(f"{target}|{step}|{uav}|{seed}".encode()).digest()
    rng_seed = int.from_bytes(digest[:8], "big")
    width = 128 if goal < 32_000 else 256 if goal < 400_000 else 512
    header = _header(target, step, uav, width, rng_seed)
    base = len(_png(header, b"", width, 0))
    row_bytes = 3 * width
    noise_bytes = max(0, goal - base)
    # Two refinements: the first estimate ignores zlib/filter overhead of the noise rows.
    for _ in range(3):
        rows = -(-noise_bytes // row_bytes)
        noise = random.Random(rng_seed).randbytes(rows * row_bytes)
        # The last row is only partly noisy, the rest of it black (compresses to ~nothing).
        used = noise_bytes - (rows - 1) * row_bytes if rows else 0
        if rows:
            noise = noise[: (rows - 1) * row_bytes + used] + bytes(row_bytes - used)
        data = _png(header, noise, width, rows)
        error = len(data) - goal
        if abs(error) <= goal * 0.02:
            break
        noise_bytes = max(0, noise_bytes - error)
    logger.debug("picture %s/%s by %s: %d bytes (goal %d)", target, step, uav, len(data), goal)
    return make_picture(target, step, uav, data)


def _header(target: str, step: int, uav: str, width: int, rng_seed: int) -> Image.Image:
    """The visible part: a seeded colour pattern with the labels written over it."""
    from PIL import Image, ImageDraw, ImageFont

    rng = random.Random(rng_seed ^ 0x5EED)
    img = Image.new("RGB", (width, _HEADER_H), (20, 30, 40))
    draw = ImageDraw.Draw(img)
    colours = [tuple(rng.randrange(60, 256) for _ in range(3)) for _ in range(4)]
    cell = 8
    for x in range(0, width, cell):  # a checkerboard stripe at the bottom of the header
        draw.rectangle([x, _HEADER_H - cell, x + cell - 1, _HEADER_H - 1], fill=colours[(x // cell) % 4])
    font = ImageFont.load_default()
    draw.text((3, 1), f"{target} s{step}", fill=(255, 255, 255), font=font)
    draw.text((3, 15), f"by {uav}", fill=colours[0], font=font)
    return img


def _png(header: Image.Image, noise: bytes, width: int, rows: int) -> bytes:
    from PIL import Image

    img = Image.new("RGB", (width, _HEADER_H + rows))
    img.paste(header, (0, 0))
    if rows:
        img.paste(Image.frombytes("RGB", (width, rows), noise), (0, _HEADER_H))
    out = io.BytesIO()
    img.save(out, format="PNG", compress_level=6)
    return out.getvalue()
