"""Draw scenarios/x.png: a hand-drawn-looking 'X' (two wobbly strokes), seeded."""

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

SIZE = 400


def stroke(draw: ImageDraw.ImageDraw, start, end, rng: np.random.Generator, width: int) -> None:
    t = np.linspace(0.0, 1.0, 60)
    line = np.outer(1 - t, start) + np.outer(t, end)
    normal = np.array([-(end[1] - start[1]), end[0] - start[0]], dtype=float)
    normal /= np.linalg.norm(normal)
    wobble = 6 * np.sin(2 * np.pi * (1.3 * t + rng.uniform())) + np.cumsum(rng.normal(0, 0.6, t.size))
    pts = line + np.outer(wobble, normal)
    widths = width * (0.8 + 0.3 * np.sin(np.pi * t))
    for (a, b), w in zip(zip(pts[:-1], pts[1:]), widths):
        draw.line([tuple(a), tuple(b)], fill=0, width=int(w))
        draw.ellipse([a[0] - w / 2, a[1] - w / 2, a[0] + w / 2, a[1] + w / 2], fill=0)


def main() -> None:
    rng = np.random.default_rng(7)
    img = Image.new("L", (SIZE, SIZE), 255)
    draw = ImageDraw.Draw(img)
    stroke(draw, (80, 70), (330, 335), rng, 26)
    stroke(draw, (320, 80), (90, 320), rng, 24)
    img = img.filter(ImageFilter.GaussianBlur(1.5))
    img.save(Path(__file__).resolve().parent.parent / "wbloc" / "scenarios" / "x.png", optimize=True)


if __name__ == "__main__":
    main()
