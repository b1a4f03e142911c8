"""Writes the example maps of dusty_gold_textured.json (run from anywhere; 64 x 64 texels).

* dust.exr (OpenEXR, float, channel R): dust height, thick in a band of "crevices" and thin
  elsewhere (0..1; the stack maps it to a thickness of 0.2 + 1.8 * texel);
* wear.png (16-bit grey PNG): lacquer wear, rougher towards the right edge (the stack maps it to
  the coat's GGX alpha 0.05 + 0.25 * texel);
* tint.png (8-bit RGB PNG): its G channel is the dust's blue absorption (sigma_a[2] =
  0.1 + 0.5 * texel).
"""

from pathlib import Path

import numpy as np
from PIL import Image

from usd_export.bake import exr_bytes
from usd_export.io import write_atomic

HERE = Path(__file__).resolve().parent
N = 64

y, x = (np.mgrid[0:N, 0:N] + 0.5) / N
dust = np.clip(np.exp(-(((y - 0.5) - 0.25 * np.sin(6.0 * x)) / 0.18) ** 2), 0.0, 1.0)
write_atomic(HERE / "dust.exr", exr_bytes({"R": dust}, tile=N))
wear = np.round(65535 * x**2).astype(np.uint16)
Image.fromarray(wear).save(HERE / "wear.png")
tint = np.zeros((N, N, 3), dtype=np.uint8)
tint[..., 1] = np.round(255 * (1.0 - y)).astype(np.uint8)
Image.fromarray(tint).save(HERE / "tint.png")
