"""Images in and out of a bake: reading parameter maps, writing the baked OpenEXR maps.

* :func:`read_channels` reads an OpenEXR file (half, float or uint channels, any names) or an
  8/16-bit PNG (texels scaled to [0, 1]: value / 255 or / 65535) into float64 arrays, one per
  channel, row 0 at the top of the image (the file's own order; the baked maps keep it, so a
  texel of an input map and the same texel of an output map sit at the same uv).
* :func:`exr_bytes` encodes float channels as a tiled OpenEXR image (float32, or half with
  ``half=True``), ZIP-compressed, as bytes: the caller writes them atomically. The same arrays
  give the same bytes (OpenEXR's writer is deterministic for a given release).

Errors are :class:`ImageError` with the reason in words (the caller adds the field path).
"""

from __future__ import annotations

import functools
import importlib
import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ImageError", "exr_bytes", "read_channels"]

#: The file types read, by extension (lower case).
IMAGE_TYPES = (".exr", ".png")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@functools.lru_cache(maxsize=1)
def _openexr() -> Any:
    """The OpenEXR module (it ships no type information: Any to mypy), imported on first use."""
    return importlib.import_module("OpenEXR")


class ImageError(ValueError):
    """An image that cannot be read as a parameter map (missing, unreadable, unsupported)."""


def _png_bit_depth(data: bytes) -> int:
    """The bit depth in a PNG's IHDR chunk (byte 24), 0 if the header is not a PNG's."""
    if len(data) < 25 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return 0
    return int(data[24])


def _read_png(path: Path) -> dict[str, np.ndarray]:
    from PIL import Image, UnidentifiedImageError

    data = path.read_bytes()
    depth = _png_bit_depth(data)
    if depth == 0:
        raise ImageError("not a PNG file")
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            mode, bands = im.mode, im.getbands()
            pixels = np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ImageError(f"unreadable PNG ({e})") from None
    if mode in ("I;16", "I;16B", "I"):           # 16-bit grey (Pillow reads it as I;16)
        return {"Y": pixels.astype(np.float64) / 65535.0}
    if depth == 16:
        # Pillow reads 16-bit colour PNGs as 8-bit RGB: refuse rather than drop 8 bits.
        raise ImageError("a 16-bit colour PNG (Pillow reads only 8 bits of each channel); "
                         "use an EXR or a 16-bit grey PNG")
    if mode == "P":
        raise ImageError("a palette PNG (colours by index, not values); save it as grey or RGB")
    if mode not in ("L", "LA", "RGB", "RGBA", "1"):
        raise ImageError(f"unsupported PNG mode {mode}")
    scale = 1.0 if mode == "1" else 255.0
    arr = pixels.astype(np.float64) / scale
    if arr.ndim == 2:
        return {"Y": arr}
    names = ["Y" if b == "L" else b for b in bands]
    return {name: arr[..., c] for c, name in enumerate(names)}


def _read_exr(path: Path) -> dict[str, np.ndarray]:
    OpenEXR = _openexr()
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        channels = f.channels()
    except Exception as e:  # OpenEXR raises RuntimeError/ValueError and others for bad files
        raise ImageError(f"unreadable OpenEXR file ({e})") from None
    out = {}
    for name, ch in channels.items():
        pixels = np.asarray(ch.pixels)
        if pixels.ndim != 2:
            raise ImageError(f"channel {name}: not a flat image (deep or sub-sampled data)")
        out[str(name)] = pixels.astype(np.float64)
    if len({a.shape for a in out.values()}) > 1:
        raise ImageError("channels of different sizes (sub-sampled channels are not read)")
    return out


def read_channels(path: str | Path) -> dict[str, np.ndarray]:
    """Every channel of an image as a float64 (H, W) array, keyed by channel name.

    PNG channels are named R, G, B, A (Y for grey, with A for grey + alpha); EXR channels keep
    their names. Raises :class:`ImageError` for a missing, unreadable or unsupported file.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in IMAGE_TYPES:
        raise ImageError(f"unsupported image type {path.suffix or '(none)'!r}; "
                         "use .exr (OpenEXR) or .png (8/16-bit)")
    if not path.exists():
        raise ImageError("no such file")
    if path.is_dir():
        raise ImageError("is a directory, not an image")
    try:
        out = _read_exr(path) if ext == ".exr" else _read_png(path)
    except OSError as e:
        raise ImageError(f"cannot read: {e.strerror or e}") from None
    if not out:
        raise ImageError("the image has no channels")
    return out


def exr_bytes(channels: Mapping[str, np.ndarray], *, tile: int, half: bool = False,
              attributes: Mapping[str, str] | None = None) -> bytes:
    """A tiled, ZIP-compressed single-part OpenEXR image of ``channels`` (each (H, W)).

    ``half`` writes 16-bit floats (about 3 significant digits, range 6e-5 .. 65504), else
    32-bit floats. ``tile`` is the EXR tile edge in pixels. ``attributes``: string header
    attributes (e.g. what the map holds).
    """
    OpenEXR = _openexr()
    dtype = np.float16 if half else np.float32
    td = OpenEXR.TileDescription()
    td.xSize = td.ySize = int(tile)
    td.mode = OpenEXR.ONE_LEVEL
    header: dict[str, object] = {"compression": OpenEXR.ZIP_COMPRESSION,
                                 "type": OpenEXR.tiledimage, "tiles": td}
    header.update(attributes or {})
    data = {name: np.ascontiguousarray(arr, dtype=dtype) for name, arr in channels.items()}
    buf = io.BytesIO()
    OpenEXR.File(header, data).write(buf)
    return buf.getvalue()
