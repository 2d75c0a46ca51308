"""Printed labels: one design per product model, drawn with Pillow from the model's print seed.

Real products are what makes a bin hard to segment: text, logos, barcodes, colour fields
and pictures run across object boundaries and hide them. Each model gets a label laid out
on its :class:`~.unwrap.PrintSurface` (a wrap's front and back, a carton's six faces, a
pouch's two sides), at ``PX_PER_M`` texels per metre so that texels are square on the
product. Everything is drawn here: Pillow's built-in font (FreeType where Pillow has it, its
bitmap font otherwise), shapes, a real EAN-13 bar pattern, procedural pictures. Nothing is
read from disk or downloaded.

A model's print seed comes from its own seed stream (``assets.build_library``), so train and
val models never share a design, and instances of one model carry the same print, as
products of one kind do.
"""

from __future__ import annotations

import colorsys
import functools
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = ["Label", "PX_PER_M", "MAX_SIDE_PX", "design_label", "ean13_digits", "ean13_modules", "brand_name"]

PX_PER_M = 3000.0  # one texel is 1/3 mm: an EAN-13 module at 100 % magnification
MAX_SIDE_PX = 2048  # longer labels get fewer texels per metre (still square)

_SYLLABLES = ("ka", "lo", "mi", "ra", "ve", "zu", "ti", "no", "sa", "pe", "bri", "gan", "del", "fo", "ru",
              "ma", "xo", "li", "ne", "ta", "qui", "sol", "vi", "ber", "co", "dan", "el", "or", "pa", "tu")
_WORDS = ("CLASSIC", "ORIGINAL", "EXTRA FRESH", "ORGANIC", "LIGHT", "ZERO", "INTENSE", "MILD", "PREMIUM",
          "NATURAL", "SPICY", "FAMILY PACK", "CRUNCHY", "SMOOTH", "CITRUS", "BERRY", "HERBAL", "MINT",
          "VANILLA", "COCOA", "TOMATO", "OLIVE", "HONEY", "SEA SALT", "WHOLE GRAIN", "SPARKLING")
_AMOUNTS = ("330 ml", "500 g", "1.5 L", "250 g", "12 x 20 g", "75 ml", "400 g", "1 kg", "200 ml", "150 g")
_BADGES = ("NEW", "BIO", "+20%", "ECO", "-30%", "XL", "VEGAN", "TOP")
_NUTRIENTS = ("Energy", "Fat", "of which saturates", "Carbohydrate", "of which sugars", "Fibre",
              "Protein", "Salt")
# EAN-13: left-half codes with odd (L) and even (G) parity, right-half (R) codes, and the
# parity pattern of the six left digits that encodes the first digit.
_EAN_L = ("0001101", "0011001", "0010011", "0111101", "0100011", "0110001", "0101111", "0111011",
          "0110111", "0001011")
_EAN_G = tuple("".join("1" if c == "0" else "0" for c in code)[::-1] for code in _EAN_L)
_EAN_R = tuple("".join("1" if c == "0" else "0" for c in code) for code in _EAN_L)
_EAN_PARITY = ("LLLLLL", "LLGLGG", "LLGGLG", "LLGGGL", "LGLLGG", "LGGLLG", "LGGGLL", "LGLGLG", "LGLGGL",
               "LGGLGL")


@dataclass(frozen=True, eq=False)
class Label:
    """One model's print.

    Attributes:
        rgba: (H, W, 4) uint8 sRGB, rows top-first; alpha 255 where ink or a label covers
            the surface, 0 where the bare surface shows (a can's metal, kraft board).
        px_per_m: texels per metre on the product.
        metallic: the print's metallic (inks on a can or a foil pouch keep some sheen).
        roughness: the print's roughness (glossy film to matte paper).
        bare: sRGB (0-1) of the unprinted substrate where it shows (kraft board), or None
            (then the material's own base colour shows there: a can's metal).
        top: (S, S, 4) uint8 print of the model's lid or cap, seen from above (x right, y
            up), a disc filling the square; or None (a bare top).
    """

    rgba: np.ndarray
    px_per_m: float
    metallic: float
    roughness: float
    bare: tuple | None = None
    top: np.ndarray | None = None

    @property
    def ink(self) -> np.ndarray:
        """(H, W) bool, where the print covers the surface."""
        return self.rgba[..., 3] >= 128


def ean13_digits(rng: np.random.Generator) -> str:
    """Twelve random digits and their EAN-13 check digit."""
    d = [int(x) for x in rng.integers(0, 10, 12)]
    check = (10 - sum(x * (3 if i % 2 else 1) for i, x in enumerate(d)) % 10) % 10
    return "".join(map(str, d + [check]))


def ean13_modules(digits: str) -> np.ndarray:
    """The 95 modules (1 = bar) of an EAN-13 symbol: guards, six left digits in the parity
    pattern the first digit selects, centre guard, six right digits."""
    parity = _EAN_PARITY[int(digits[0])]
    left = "".join((_EAN_L if p == "L" else _EAN_G)[int(c)] for p, c in zip(parity, digits[1:7]))
    right = "".join(_EAN_R[int(c)] for c in digits[7:13])
    return np.array([c == "1" for c in "101" + left + "01010" + right + "101"])


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


def _words(rng, n: int) -> str:
    """``n`` made-up words of one to three syllables."""
    syl = rng.integers(len(_SYLLABLES), size=3 * n)
    lengths = rng.integers(1, 4, size=n)
    return " ".join("".join(_SYLLABLES[i] for i in syl[3 * k: 3 * k + m]) for k, m in enumerate(lengths))


def brand_name(rng: np.random.Generator) -> str:
    """A made-up brand: two or three syllables."""
    name = "".join(_pick(rng, _SYLLABLES) for _ in range(int(rng.integers(2, 4))))
    return name.upper() if rng.random() < 0.5 else name.capitalize()


@functools.lru_cache(maxsize=256)
def _font(size: int):
    # Pillow 10.1+ embeds a scalable font (load_default with a size); older Pillows and
    # builds without FreeType give the fixed bitmap font.
    try:
        return ImageFont.load_default(size=max(6, int(size)))
    except TypeError:
        return ImageFont.load_default()


def _rgb(h, s, v) -> tuple:
    return tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0), 1), min(max(v, 0), 1)))


def _luma(c) -> float:
    return 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]


@dataclass
class _Style:
    bg: tuple
    bg2: tuple
    accent: tuple
    ink: tuple  # text on bg
    paper: tuple  # light field for tables and codes
    brand: str
    word: str
    full: bool  # the background is printed (else the bare surface shows between prints)


def _style(rng, full: bool, dark_ink: tuple | None = None) -> _Style:
    h = rng.random()
    scheme = rng.integers(4)
    if scheme == 0:  # bright, saturated
        bg = _rgb(h, rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.0))
    elif scheme == 1:  # dark premium
        bg = _rgb(h, rng.uniform(0.3, 0.9), rng.uniform(0.08, 0.3))
    elif scheme == 2:  # white or cream
        bg = _rgb(h, rng.uniform(0.0, 0.12), rng.uniform(0.88, 1.0))
    else:  # pastel
        bg = _rgb(h, rng.uniform(0.2, 0.45), rng.uniform(0.8, 0.95))
    bg2 = _rgb(h + rng.uniform(0.25, 0.75), rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.95))
    accent = _rgb(h + rng.uniform(-0.15, 0.15) + 0.5 * rng.integers(2), rng.uniform(0.7, 1.0), rng.uniform(0.6, 1.0))
    ink = dark_ink or ((20, 20, 25) if _luma(bg) > 140 else (250, 250, 245))
    return _Style(bg, bg2, accent, ink, (250, 250, 245), brand_name(rng), _pick(rng, _WORDS), full)


def _fit_font(draw, text: str, max_w: float, max_h: float, stroke: int = 0):
    """The largest font (and its text box) that fits ``text`` into max_w x max_h px."""
    size = max(6, int(max_h))
    for _ in range(12):
        font = _font(size)
        x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font, stroke_width=stroke)
        if (x1 - x0 <= max_w and y1 - y0 <= max_h) or size <= 6:
            return font, (x0, y0, x1, y1)
        size = max(6, int(size * min(max_w / max(x1 - x0, 1), max_h / max(y1 - y0, 1)) * 0.97))
    return font, (x0, y0, x1, y1)


def _text(draw, box, text, fill, stroke=0, stroke_fill=None, align="centre"):
    """Draw ``text`` as large as fits in ``box`` (x0, y0, x1, y1), centred vertically."""
    x0, y0, x1, y1 = box
    font, (tx0, ty0, tx1, ty1) = _fit_font(draw, text, x1 - x0, y1 - y0, stroke)
    x = x0 + ((x1 - x0) - (tx1 - tx0)) / 2 - tx0 if align == "centre" else x0 - tx0
    y = y0 + ((y1 - y0) - (ty1 - ty0)) / 2 - ty0
    draw.text((x, y), text, fill=fill, font=font, stroke_width=stroke, stroke_fill=stroke_fill)


def _noise(w: int, h: int, rng, cells: int = 6) -> np.ndarray:
    """(h, w) float in [0, 1]: smooth value noise of a few octaves."""
    out = np.zeros((h, w))
    amp, total = 1.0, 0.0
    for k in range(3):
        n = cells * 2 ** k
        small = Image.fromarray((rng.random((n, n)) * 255).astype(np.uint8))
        out += amp * np.asarray(small.resize((w, h), Image.BICUBIC), float) / 255.0
        total += amp
        amp *= 0.5
    out /= total
    return (out - out.min()) / max(np.ptp(out), 1e-6)


def _picture(w: int, h: int, rng, style: _Style) -> Image.Image:
    """A small procedural picture (fruit, landscape, food texture or sunburst), RGBA."""
    w, h = max(w, 8), max(h, 8)
    kind = rng.integers(4)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    if kind == 1:  # landscape: sky, sun, ridges
        sky = np.array(_rgb(rng.uniform(0.5, 0.65), rng.uniform(0.3, 0.7), 1.0), float)
        low = np.array(_rgb(rng.uniform(0.0, 0.15), rng.uniform(0.2, 0.6), 1.0), float)
        t = (np.arange(h) / h)[:, None, None]
        img = Image.fromarray(((1 - t) * sky + t * low).repeat(w, 1).astype(np.uint8)).convert("RGBA")
        d = ImageDraw.Draw(img)
        r = rng.uniform(0.08, 0.18) * min(w, h)
        cx, cy = rng.uniform(0.2, 0.8) * w, rng.uniform(0.15, 0.45) * h
        d.ellipse((cx - r, cy - r, cx + r, cy + r), fill=_rgb(rng.uniform(0.08, 0.15), 0.8, 1.0))
        for k in range(int(rng.integers(2, 4))):
            base = h * (0.45 + 0.18 * k)
            xs = np.linspace(0, w, 12)
            ys = base + np.cumsum(rng.normal(0, 0.06 * h, 12))
            d.polygon([(0, h)] + list(zip(xs, ys)) + [(w, h)],
                      fill=_rgb(rng.uniform(0.2, 0.45), rng.uniform(0.4, 0.9), 0.7 - 0.2 * k))
        return img
    if kind == 2:  # food: a warm noise texture in a bowl
        n = _noise(w, h, rng, int(rng.integers(4, 12)))
        c0 = np.array(_rgb(rng.uniform(0.0, 0.12), rng.uniform(0.5, 0.9), rng.uniform(0.3, 0.5)), float)
        c1 = np.array(_rgb(rng.uniform(0.05, 0.17), rng.uniform(0.3, 0.8), rng.uniform(0.8, 1.0)), float)
        tex = (c0 + n[..., None] * (c1 - c0)).astype(np.uint8)
        img = Image.new("RGBA", (w, h), (*style.paper, 255))
        mask = Image.new("L", (w, h), 0)
        ImageDraw.Draw(mask).ellipse((0.05 * w, 0.1 * h, 0.95 * w, 0.9 * h), fill=255)
        img.paste(Image.fromarray(tex).convert("RGBA"), (0, 0), mask)
        ImageDraw.Draw(img).ellipse((0.05 * w, 0.1 * h, 0.95 * w, 0.9 * h), outline=style.accent,
                                    width=max(1, int(0.03 * min(w, h))))
        return img
    if kind == 3:  # sunburst
        ang = np.arctan2(yy - 0.5 * h / max(h, w), xx - 0.5 * w / max(h, w))
        rays = int(rng.integers(8, 20))
        on = (np.floor((ang + np.pi) / (2 * np.pi) * 2 * rays) % 2).astype(bool)
        img = np.where(on[..., None], np.array(style.accent), np.array(style.bg2)).astype(np.uint8)
        return Image.fromarray(img).convert("RGBA")
    # fruit: shaded circles with a leaf
    img = Image.new("RGBA", (w, h), (*style.paper, 255))
    arr = np.asarray(img).copy()
    for _ in range(int(rng.integers(1, 4))):
        r = rng.uniform(0.22, 0.4) * min(w, h)
        cx, cy = rng.uniform(r, max(r + 1, w - r)), rng.uniform(r, max(r + 1, h - r))
        col = np.array(_rgb(_pick(rng, (0.0, 0.07, 0.12, 0.3, 0.95)), rng.uniform(0.7, 1.0), 0.95), float)
        yy2, xx2 = np.mgrid[0:h, 0:w]
        d2 = ((xx2 - cx) ** 2 + (yy2 - cy) ** 2) / r ** 2
        shade = np.clip(1.1 - 0.6 * (((xx2 - cx + 0.4 * r) ** 2 + (yy2 - cy + 0.4 * r) ** 2) / r ** 2), 0.35, 1.0)
        inside = d2 <= 1
        arr[inside, :3] = np.clip(col * shade[inside, None], 0, 255).astype(np.uint8)
    img = Image.fromarray(arr)
    d = ImageDraw.Draw(img)
    lx, ly = rng.uniform(0.3, 0.7) * w, rng.uniform(0.05, 0.3) * h
    d.ellipse((lx, ly, lx + 0.25 * w, ly + 0.12 * h), fill=_rgb(0.3, 0.8, 0.6))
    return img


def _logo(size: int, rng, style: _Style) -> Image.Image:
    """A brand mark: a filled shape with the brand's initial."""
    s = max(size, 8)
    img = Image.new("RGBA", (s, s), (0, 0, 0, 0))
    d = ImageDraw.Draw(img)
    kind = rng.integers(5)
    fill = style.accent
    if kind == 0:
        d.ellipse((0, 0, s - 1, s - 1), fill=fill, outline=style.ink, width=max(1, s // 20))
    elif kind == 1:  # star
        n = int(rng.integers(5, 9))
        ang = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False) - np.pi / 2
        rad = np.where(np.arange(2 * n) % 2 == 0, 0.5, 0.5 * rng.uniform(0.45, 0.7)) * (s - 1)
        d.polygon(list(zip(s / 2 + rad * np.cos(ang), s / 2 + rad * np.sin(ang))), fill=fill)
    elif kind == 2:  # diamond
        d.polygon([(s / 2, 0), (s - 1, s / 2), (s / 2, s - 1), (0, s / 2)], fill=fill)
    elif kind == 3:  # shield
        d.polygon([(0, 0), (s - 1, 0), (s - 1, 0.55 * s), (s / 2, s - 1), (0, 0.55 * s)], fill=fill)
    else:
        d.rounded_rectangle((0, 0, s - 1, s - 1), radius=s // 5, fill=fill)
    colour = (255, 255, 255) if _luma(fill) < 150 else (20, 20, 25)
    _text(d, (0.2 * s, 0.18 * s, 0.8 * s, 0.72 * s), style.brand[0].upper(), colour)
    return img


def _barcode(draw, box, rng, style: _Style) -> None:
    """A real EAN-13 symbol (one texel per module where it fits) with its digits below."""
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    digits = ean13_digits(rng)
    modules = ean13_modules(digits)
    quiet = 11
    m = max(1, int((x1 - x0) // (95 + 2 * quiet)))
    w = (95 + 2 * quiet) * m
    h = y1 - y0
    draw.rectangle((x0, y0, x0 + w - 1, y1), fill=style.paper)
    bar_h = int(0.78 * h)
    for i in np.flatnonzero(modules):
        bx = x0 + (quiet + int(i)) * m
        draw.rectangle((bx, y0 + 1, bx + m - 1, y0 + bar_h), fill=(10, 10, 10))
    _text(draw, (x0 + quiet * m, y0 + bar_h + 1, x0 + w - quiet * m, y1 - 1),
          f"{digits[0]} {digits[1:7]} {digits[7:]}", (10, 10, 10))


def _fine_print(draw, box, rng, colour) -> None:
    """Lines of small made-up words filling ``box``."""
    x0, y0, x1, y1 = box
    line = max(7, int(rng.uniform(7, 11)))
    font = _font(line)
    y = y0
    while y + line <= y1:
        text = _words(rng, int(max(3, (x1 - x0) / (line * 2.2))))
        length = draw.textlength(text, font=font)
        if length > x1 - x0:  # cut to the width (glyphs are about equally wide)
            text = text[: int(len(text) * (x1 - x0) / length)]
        draw.text((x0, y), text, fill=colour, font=font)
        y += int(line * 1.25)


def _nutrition(draw, box, rng, style: _Style) -> None:
    """A nutrition table: header, rows of nutrient and amount, rules between rows."""
    x0, y0, x1, y1 = box
    draw.rectangle(box, fill=style.paper, outline=(10, 10, 10), width=max(1, int(0.01 * (x1 - x0))))
    rows = ["Nutrition per 100 g"] + list(_NUTRIENTS[: int(rng.integers(5, 9))])
    rh = (y1 - y0) / len(rows)
    for k, name in enumerate(rows):
        ry = y0 + k * rh
        if k == 0:
            _text(draw, (x0 + 3, ry + 1, x1 - 3, ry + rh - 1), name, (10, 10, 10), stroke=0, align="left")
        else:
            value = f"{rng.uniform(0.1, 60):.1f} g" if name != "Energy" else f"{int(rng.integers(200, 2200))} kJ"
            _text(draw, (x0 + 3, ry + 1, x0 + 0.62 * (x1 - x0), ry + rh - 1), name, (10, 10, 10), align="left")
            _text(draw, (x0 + 0.66 * (x1 - x0), ry + 1, x1 - 3, ry + rh - 1), value, (10, 10, 10), align="left")
        draw.line((x0, ry, x1, ry), fill=(10, 10, 10), width=max(1, int(rh * (0.12 if k == 1 else 0.04))))


def _recycle(draw, box, colour) -> None:
    x0, y0, x1, y1 = box
    s = min(x1 - x0, y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    pts = [(cx + 0.45 * s * np.cos(a), cy + 0.45 * s * np.sin(a)) for a in np.deg2rad([-90, 30, 150])]
    draw.polygon(pts, outline=colour, width=max(1, int(s / 10)))
    for p in pts:
        draw.ellipse((p[0] - s / 10, p[1] - s / 10, p[0] + s / 10, p[1] + s / 10), fill=colour)


def _front(img: Image.Image, rng, style: _Style) -> None:
    """Brand, logo, picture, product line, amount and a badge."""
    w, h = img.size
    d = ImageDraw.Draw(img)
    m = 0.06 * min(w, h)
    layout = rng.integers(3)
    logo = _logo(int(rng.uniform(0.16, 0.3) * min(w, h)), rng, style)
    if layout == 0:  # picture below the brand
        brand_box = (m, m + logo.size[1] * 0.9, w - m, m + logo.size[1] * 0.9 + 0.22 * h)
        pic_box = (0.15 * w, brand_box[3] + m, 0.85 * w, h - 0.2 * h)
        img.alpha_composite(logo, (int(w / 2 - logo.size[0] / 2), int(m)))
    elif layout == 1:  # picture on one side
        brand_box = (m, m, 0.55 * w, 0.3 * h)
        pic_box = (0.55 * w, m, w - m, h - 0.25 * h)
        img.alpha_composite(logo, (int(m), int(min(0.35 * h, h - logo.size[1] - 1))))
    else:  # a full-width picture band
        pic_box = (0, 0.42 * h, w, 0.78 * h)
        brand_box = (m + logo.size[0], m, w - m, 0.38 * h)
        img.alpha_composite(logo, (int(m / 2), int(m)))
    stroke = max(1, int(0.012 * h)) if rng.random() < 0.5 else 0
    _text(d, brand_box, style.brand, style.ink, stroke=stroke,
          stroke_fill=style.accent if stroke else None)
    px0, py0, px1, py1 = (int(v) for v in pic_box)
    if px1 - px0 > 8 and py1 - py0 > 8:
        pic = _picture(px1 - px0, py1 - py0, rng, style)
        if rng.random() < 0.4 and layout != 2:
            mask = Image.new("L", pic.size, 0)
            ImageDraw.Draw(mask).ellipse((0, 0, pic.size[0] - 1, pic.size[1] - 1), fill=255)
            img.paste(pic, (px0, py0), mask)
        else:
            img.alpha_composite(pic, (px0, py0))
    _text(d, (m, h - 0.19 * h, 0.7 * w, h - 0.08 * h), style.word, style.ink)
    _text(d, (0.72 * w, h - 0.19 * h, w - m, h - 0.08 * h), _pick(rng, _AMOUNTS), style.ink)
    if rng.random() < 0.5:
        r = 0.1 * min(w, h)
        cx, cy = w - m - r, m + r
        d.ellipse((cx - r, cy - r, cx + r, cy + r), fill=style.bg2)
        _text(d, (cx - 0.75 * r, cy - 0.45 * r, cx + 0.75 * r, cy + 0.45 * r), _pick(rng, _BADGES),
              (255, 255, 255) if _luma(style.bg2) < 150 else (10, 10, 10))


def _back(img: Image.Image, rng, style: _Style) -> None:
    """Nutrition table, barcode, fine print and a recycling mark."""
    w, h = img.size
    d = ImageDraw.Draw(img)
    m = 0.05 * min(w, h)
    _text(d, (m, m, w - m, m + 0.12 * h), style.brand, style.ink)
    table_w = 0.55 * w
    _nutrition(d, (m, 0.2 * h, m + table_w, 0.2 * h + 0.5 * h), rng, style)
    _fine_print(d, (m + table_w + m, 0.2 * h, w - m, 0.7 * h), rng, style.ink)
    code_w = min(w - 2 * m, 0.6 * w)
    _barcode(d, (m, 0.74 * h, m + code_w, h - m), rng, style)
    _recycle(d, (w - m - 0.14 * min(w, h), 0.76 * h, w - m, 0.76 * h + 0.14 * min(w, h)), style.ink)


def _side(img: Image.Image, rng, style: _Style, barcode: bool) -> None:
    w, h = img.size
    d = ImageDraw.Draw(img)
    m = 0.06 * min(w, h)
    _text(d, (m, m, w - m, 0.45 * h), style.brand, style.ink)
    if barcode and w > 60:
        _barcode(d, (m, 0.55 * h, min(w - m, m + 200), h - m), rng, style)
    else:
        _fine_print(d, (m, 0.5 * h, w - m, h - m), rng, style.ink)


def _pattern(sheet: Image.Image, rng, style: _Style, scale: float) -> None:
    """A repeating print over the whole sheet at a 4-15 mm period: dots, stripes, checks,
    zigzags or the brand name in rows (packaging rarely leaves a colour field plain)."""
    w, h = sheet.size
    d = ImageDraw.Draw(sheet)
    period = max(6, int(rng.uniform(0.004, 0.015) * scale))
    colour = style.bg2 if rng.random() < 0.6 else style.accent
    kind = rng.integers(5)
    if kind == 0:  # dots
        r = period * rng.uniform(0.18, 0.35)
        for y in range(0, h + period, period):
            shift = period / 2 if (y // period) % 2 else 0
            for x in np.arange(shift, w + period, period):
                d.ellipse((x - r, y - r, x + r, y + r), fill=colour)
    elif kind == 1:  # stripes, straight or slanted
        slant = h * rng.choice([0.0, 0.5, 1.0])
        width = period * rng.uniform(0.25, 0.5)
        for x in np.arange(-slant - period, w + period, period):
            d.polygon([(x, h), (x + width, h), (x + width + slant, 0), (x + slant, 0)], fill=colour)
    elif kind == 2:  # checks
        for y in range(0, h, period):
            for x in range((y // period) % 2 * period, w, 2 * period):
                d.rectangle((x, y, x + period - 1, y + period - 1), fill=colour)
    elif kind == 3:  # zigzag lines
        amp = period * 0.4
        xs = np.arange(0, w + period, period / 2)
        for y in range(0, h + period, period):
            pts = [(x, y + (amp if k % 2 else -amp)) for k, x in enumerate(xs)]
            d.line(pts, fill=colour, width=max(1, period // 5))
    else:  # the brand in rows
        font = _font(max(7, int(period * 0.8)))
        text = ("  " + style.brand) * int(2 + w / max(1.0, d.textlength(style.brand + "  ", font=font)))
        for k, y in enumerate(range(0, h, int(period * 1.2))):
            d.text((-(k % 2) * period * 1.5, y), text, fill=colour, font=font)


def _photo(w: int, h: int, rng, style: _Style) -> np.ndarray:
    """(h, w, 3) uint8: a full-bleed 'photograph' (coloured fractal noise with speckles)."""
    n = _noise(w, h, rng, int(rng.integers(6, 16)))
    stops = np.array([style.bg, style.bg2, style.accent], float)
    t = n[..., None] * 2
    img = np.where(t < 1, stops[0] + t * (stops[1] - stops[0]), stops[1] + (t - 1) * (stops[2] - stops[1]))
    speck = rng.random((h, w)) < 0.01
    img[speck] = 255 - img[speck]
    return np.clip(img, 0, 255).astype(np.uint8)


def _background(sheet: Image.Image, rng, style: _Style, scale: float) -> None:
    """Colour fields across the whole sheet: a fill (printed labels), bands or a wave, and on
    most a repeating pattern or a photograph."""
    w, h = sheet.size
    d = ImageDraw.Draw(sheet)
    if style.full:
        d.rectangle((0, 0, w, h), fill=style.bg)
    kind = rng.integers(5)
    if kind == 0:  # horizontal bands
        for _ in range(int(rng.integers(1, 4))):
            y = rng.uniform(0, h)
            d.rectangle((0, y, w, y + rng.uniform(0.04, 0.15) * h), fill=style.bg2)
    elif kind == 1:  # a wave
        xs = np.linspace(0, w, 64)
        ys = h * (rng.uniform(0.55, 0.8) + 0.08 * np.sin(xs / w * 2 * np.pi * rng.integers(1, 5)
                                                          + rng.uniform(0, 6.3)))
        d.polygon([(0, h)] + list(zip(xs, ys)) + [(w, h)], fill=style.bg2)
    elif kind == 2:  # wide diagonal bands
        step = rng.uniform(0.1, 0.3) * h
        for x in np.arange(-h, w, 2 * step):
            d.polygon([(x, h), (x + step, h), (x + step + h, 0), (x + h, 0)], fill=style.bg2)
    elif kind == 3 and style.full:  # a photograph, full bleed
        sheet.paste(Image.fromarray(_photo(w, h, rng, style)).convert("RGBA"), (0, 0))
        return
    elif style.full:  # a vertical gradient
        t = (np.arange(h) / max(h - 1, 1))[:, None, None]
        grad = (1 - t) * np.array(style.bg) + t * np.array(style.bg2)
        sheet.paste(Image.fromarray(grad.repeat(w, 1).astype(np.uint8)).convert("RGBA"), (0, 0))
    if rng.random() < 0.8:
        _pattern(sheet, rng, style, scale)


def _panel_image(panel, scale, rng, style, role: str, barcode: bool) -> tuple[Image.Image, tuple]:
    """A panel's content, drawn upright (rotated a quarter turn on tall panels)."""
    w, h = max(1, int(round(panel.w * scale))), max(1, int(round(panel.h * scale)))
    tall = h > 1.35 * w
    img = Image.new("RGBA", (h, w) if tall else (w, h), (0, 0, 0, 0))
    if role == "front":
        _front(img, rng, style)
    elif role == "back":
        _back(img, rng, style)
    else:
        _side(img, rng, style, barcode)
    if tall:
        img = img.transpose(Image.Transpose.ROTATE_90 if rng.random() < 0.5 else Image.Transpose.ROTATE_270)
    return img, (w, h)


# Share of models whose lid or cap is printed (jar lids nearly always are; drinks cans rarely).
_TOP_PRINTED = {"jar": 0.9, "can": 0.6, "canister": 0.8, "bottle": 0.5, "tall_bottle": 0.5}


def _top(radius_m: float, rng, style: _Style) -> np.ndarray:
    """A lid or cap print: a disc in the label's colours with rings, the brand or its mark,
    and on a wide lid a line of small print."""
    s = max(16, int(round(2 * radius_m * PX_PER_M)))
    img = Image.new("RGBA", (s, s), (*style.bg, 0))
    d = ImageDraw.Draw(img)
    d.ellipse((0, 0, s - 1, s - 1), fill=style.bg)
    for k in range(int(rng.integers(1, 4))):
        r = s / 2 * rng.uniform(0.55, 0.97)
        d.ellipse((s / 2 - r, s / 2 - r, s / 2 + r, s / 2 + r), outline=style.bg2 if k % 2 == 0 else style.accent,
                  width=max(1, int(s * rng.uniform(0.01, 0.04))))
    if radius_m < 0.022:  # a cap: the brand's mark
        logo = _logo(int(0.6 * s), rng, style)
        img.alpha_composite(logo, (int(0.2 * s), int(0.2 * s)))
    else:
        stroke = max(1, int(0.01 * s))
        _text(d, (0.17 * s, 0.3 * s, 0.83 * s, 0.55 * s), style.brand, style.ink, stroke=stroke,
              stroke_fill=style.accent)
        _text(d, (0.25 * s, 0.6 * s, 0.75 * s, 0.7 * s), f"BEST BEFORE {rng.integers(1, 13):02d}/{rng.integers(26, 31)}",
              style.ink)
        logo = _logo(int(0.16 * s), rng, style)
        img.alpha_composite(logo, (int(0.42 * s), int(0.1 * s)))
    mask = Image.new("L", (s, s), 0)
    ImageDraw.Draw(mask).ellipse((0, 0, s - 1, s - 1), fill=255)
    rgba = np.asarray(img).copy()
    rgba[..., 3] = np.minimum(rgba[..., 3], np.asarray(mask))
    return rgba


def design_label(surface, family: str, seed: int, top_radius_m: float | None = None) -> Label:
    """Draw the label of one model.

    Args:
        surface: the model's :class:`~.unwrap.PrintSurface` (its size and panels).
        family: the model's family; it picks the substrate (metal can, paper label,
            printed board or kraft, film).
        seed: the model's print seed.
        top_radius_m: radius of the model's lid or cap disc (``assets.top_disc``), or None;
            a share of models (``_TOP_PRINTED``) get a printed top.
    """
    rng = np.random.default_rng(seed)
    width_m, height_m = surface.size_m
    scale = min(PX_PER_M, MAX_SIDE_PX / max(width_m, height_m))
    W, H = max(8, int(round(width_m * scale))), max(8, int(round(height_m * scale)))
    bare = None
    full = True
    metallic, roughness = 0.0, float(rng.uniform(0.25, 0.6))
    dark_ink = None
    if family in ("can",):
        # Most can inks lie on a white base coat under a clear varnish (a dielectric print);
        # a fifth are transparent inks over the bare metal, which keep its sheen.
        metallic = float(rng.uniform(0.3, 0.7)) if rng.random() < 0.2 else 0.0
        roughness = float(rng.uniform(0.2, 0.45))
        full = rng.random() >= 0.25  # else bare metal between the prints
    elif family in ("box", "carton", "slim_box") and rng.random() < 0.25:
        full = False  # kraft board printed in one or two inks
        bare = tuple(c / 255.0 for c in _rgb(rng.uniform(0.07, 0.1), rng.uniform(0.35, 0.55), rng.uniform(0.55, 0.75)))
        dark_ink = _rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.8), rng.uniform(0.05, 0.3))
        roughness = float(rng.uniform(0.75, 0.9))
    elif family == "pouch":
        # Foil-lined bags are printed over a white underlay, but for a share that lets the foil show.
        metallic = float(rng.uniform(0.2, 0.5)) if rng.random() < 0.2 else 0.0
        roughness = float(rng.uniform(0.1, 0.3))
    style = _style(rng, full, dark_ink)
    if not full:
        style.bg2 = dark_ink if family != "can" else style.bg2
        style.accent = dark_ink if family != "can" else style.accent
    sheet = Image.new("RGBA", (W, H), (*style.bg, 0))
    _background(sheet, rng, style, scale)
    sx, sy = W / width_m, H / height_m
    coded = False
    for panel in surface.panels:
        role = panel.name
        img, (pw, ph) = _panel_image(panel, sx, rng, style, role, barcode=not coded and role == "side")
        coded |= role == "side" and img.size[0] > 60
        x0 = int(round(panel.x * sx))
        y0 = H - int(round((panel.y + panel.h) * sy))
        if not full and role == "front":
            # Kraft and bare metal still carry a printed field under the brand.
            ImageDraw.Draw(sheet).rectangle((x0, y0 + 0.1 * ph, x0 + pw, y0 + 0.55 * ph),
                                            fill=(*style.bg, 255) if family == "can" else (250, 250, 245, 255))
        sheet.alpha_composite(img.resize((pw, ph)) if img.size != (pw, ph) else img, (x0, y0))
    rgba = np.asarray(sheet).copy()
    if not full:
        # Under bare surface the colour still matters at texel edges (filtering): the print's own.
        rgba[rgba[..., 3] == 0, :3] = style.bg2
    top = None
    if top_radius_m is not None and rng.random() < _TOP_PRINTED.get(family, 0.0):
        top = _top(top_radius_m, rng, style)
    return Label(rgba=rgba, px_per_m=float(scale), metallic=metallic, roughness=roughness, bare=bare, top=top)

