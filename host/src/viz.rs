//! Pictures: colour-mapped depth with a labelled scale bar, and side-by-side panels.
//!
//! The colour map is *turbo* (Mikhail 2019, polynomial approximation), near = red,
//! far = blue: `t = (d - near) / (far - near)` mapped from 1 to 0. Pixels without a
//! value are black. Labels use a built-in 3x5 pixel font (digits, '.', 'm'), drawn
//! at an integer zoom, so pictures need no font files.

/// An 8-bit RGB picture.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB, row-major.
    pub rgb: Vec<u8>,
}

impl Picture {
    /// A black picture.
    pub fn new(width: usize, height: usize) -> Self {
        Picture {
            width,
            height,
            rgb: vec![0; width * height * 3],
        }
    }

    /// From f32 RGB in `[0, 1]` (HWC).
    pub fn from_rgb_f32(width: usize, height: usize, rgb: &[f32]) -> Self {
        Picture {
            width,
            height,
            rgb: rgb
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect(),
        }
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Copies `other` with its top-left corner at `(x0, y0)` (clipped).
    pub fn blit(&mut self, other: &Picture, x0: usize, y0: usize) {
        for y in 0..other.height {
            for x in 0..other.width {
                let i = (y * other.width + x) * 3;
                self.put(
                    x0 + x,
                    y0 + y,
                    [other.rgb[i], other.rgb[i + 1], other.rgb[i + 2]],
                );
            }
        }
    }

    /// Pictures side by side, `gap` pixels apart, on black.
    pub fn row(items: &[&Picture], gap: usize) -> Picture {
        let w = items.iter().map(|p| p.width).sum::<usize>() + gap * items.len().saturating_sub(1);
        let h = items.iter().map(|p| p.height).max().unwrap_or(0);
        let mut out = Picture::new(w, h);
        let mut x = 0;
        for p in items {
            out.blit(p, x, 0);
            x += p.width + gap;
        }
        out
    }

    /// Draws `text` (digits, letters (lower case drawn as capitals, except an 'm'
    /// right after a digit: the metre unit), space and `. - / ( ) = : < + %`) in
    /// `colour`, `zoom` pixels per font pixel.
    pub fn text(&mut self, x0: usize, y0: usize, text: &str, zoom: usize, colour: [u8; 3]) {
        let mut x = x0;
        let mut previous = ' ';
        for ch in text.chars() {
            let unit = ch == 'm' && previous.is_ascii_digit();
            previous = ch;
            let glyph = if unit {
                METRE
            } else {
                glyph(ch.to_ascii_uppercase())
            };
            for (gy, row) in glyph.iter().enumerate() {
                for gx in 0..3 {
                    if row & (0b100 >> gx) != 0 {
                        for zy in 0..zoom {
                            for zx in 0..zoom {
                                self.put(x + gx * zoom + zx, y0 + gy * zoom + zy, colour);
                            }
                        }
                    }
                }
            }
            x += 4 * zoom;
        }
    }
}

/// The metre unit's small 'm' (after a number: "2.50m").
const METRE: [u8; 5] = [0b000, 0b000, 0b111, 0b111, 0b101];

/// 3x5 glyphs, one row per entry, bit 2 = left column.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '/' => [0b001, 0b001, 0b010, 0b100, 0b100],
        '(' => [0b010, 0b100, 0b100, 0b100, 0b010],
        ')' => [0b010, 0b001, 0b001, 0b001, 0b010],
        '=' => [0b000, 0b111, 0b000, 0b111, 0b000],
        ':' => [0b000, 0b010, 0b000, 0b010, 0b000],
        '<' => [0b001, 0b010, 0b100, 0b010, 0b001],
        '+' => [0b000, 0b010, 0b111, 0b010, 0b000],
        '%' => [0b101, 0b001, 0b010, 0b100, 0b101],
        'A' => [0b010, 0b101, 0b111, 0b101, 0b101],
        'B' => [0b110, 0b101, 0b110, 0b101, 0b110],
        'C' => [0b011, 0b100, 0b100, 0b100, 0b011],
        'D' => [0b110, 0b101, 0b101, 0b101, 0b110],
        'E' => [0b111, 0b100, 0b110, 0b100, 0b111],
        'F' => [0b111, 0b100, 0b110, 0b100, 0b100],
        'G' => [0b011, 0b100, 0b101, 0b101, 0b011],
        'H' => [0b101, 0b101, 0b111, 0b101, 0b101],
        'I' => [0b111, 0b010, 0b010, 0b010, 0b111],
        'J' => [0b001, 0b001, 0b001, 0b101, 0b010],
        'K' => [0b101, 0b101, 0b110, 0b101, 0b101],
        'L' => [0b100, 0b100, 0b100, 0b100, 0b111],
        'M' => [0b101, 0b111, 0b111, 0b101, 0b101],
        'N' => [0b110, 0b101, 0b101, 0b101, 0b101],
        'O' => [0b010, 0b101, 0b101, 0b101, 0b010],
        'P' => [0b110, 0b101, 0b110, 0b100, 0b100],
        'Q' => [0b010, 0b101, 0b101, 0b110, 0b011],
        'R' => [0b110, 0b101, 0b110, 0b101, 0b101],
        'S' => [0b011, 0b100, 0b010, 0b001, 0b110],
        'T' => [0b111, 0b010, 0b010, 0b010, 0b010],
        'U' => [0b101, 0b101, 0b101, 0b101, 0b111],
        'V' => [0b101, 0b101, 0b101, 0b101, 0b010],
        'W' => [0b101, 0b101, 0b111, 0b111, 0b101],
        'X' => [0b101, 0b101, 0b010, 0b101, 0b101],
        'Y' => [0b101, 0b101, 0b010, 0b010, 0b010],
        'Z' => [0b111, 0b001, 0b010, 0b100, 0b111],
        c if c.is_ascii_lowercase() => glyph(c.to_ascii_uppercase()),
        _ => [0; 5],
    }
}

/// Turbo colour map at `t` in `[0, 1]` (polynomial fit by its author).
pub fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.13572138
        + t * (4.6153926
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.1066733
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(r), q(g), q(b)]
}

/// Depth range for display: the 2nd and 98th percentiles of the valid values
/// (so a few outliers do not wash out the picture), or `None` if there are none.
pub fn depth_range(depth: &[f32]) -> Option<(f32, f32)> {
    let mut v: Vec<f32> = depth
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.02), at(0.98));
    Some(if hi > lo { (lo, hi) } else { (lo, lo + 1e-3) })
}

/// Colour-mapped depth (near red, far blue, no value black) with a scale bar
/// below it labelled with the range in metres.
pub fn depth_picture(width: usize, height: usize, depth: &[f32], range: (f32, f32)) -> Picture {
    let zoom = (width / 160).max(1);
    let bar_h = 8 * zoom + 6 * zoom + 4;
    let mut p = Picture::new(width, height + bar_h);
    let (near, far) = range;
    let t = |d: f32| 1.0 - ((d - near) / (far - near)) as f64;
    for y in 0..height {
        for x in 0..width {
            let d = depth[y * width + x];
            let c = if d.is_finite() && d > 0.0 {
                turbo(t(d))
            } else {
                [0, 0, 0]
            };
            p.put(x, y, c);
        }
    }
    // The bar: near (left) to far (right).
    for x in 0..width {
        let c = turbo(1.0 - x as f64 / (width.max(2) - 1) as f64);
        for y in 0..6 * zoom {
            p.put(x, height + 2 + y, c);
        }
    }
    let white = [255, 255, 255];
    let ty = height + 4 + 6 * zoom;
    p.text(1, ty, &format!("{near:.2}m"), zoom, white);
    let label = format!("{far:.2}m");
    let lw = label.len() * 4 * zoom;
    p.text(width.saturating_sub(lw + 1), ty, &label, zoom, white);
    p
}

/// One line of a chart: its points and its colour.
pub type Series<'a> = (&'a [(f64, f64)], [u8; 3]);

/// A line chart of `series` (points `(x, y)` and a colour) on a white background
/// with a frame, the x range labelled below and the y range at the left; each
/// series is scaled to the shared y range. `log_y` plots `log10(y)`.
pub fn line_chart(width: usize, height: usize, series: &[Series<'_>], log_y: bool) -> Picture {
    let mut p = Picture {
        width,
        height,
        rgb: vec![255; width * height * 3],
    };
    let ty = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(s, _)| s.iter().map(|&(x, y)| (x, ty(y))))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if pts.is_empty() {
        return p;
    }
    let (x0, x1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &(x, _)| (a.min(x), b.max(x)));
    let (y0, y1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &(_, y)| (a.min(y), b.max(y)));
    let (x1, y1) = (
        if x1 > x0 { x1 } else { x0 + 1.0 },
        if y1 > y0 { y1 } else { y0 + 1.0 },
    );
    let (l, r, t, b) = (44usize, width - 8, 8usize, height - 20);
    let black = [0, 0, 0];
    for x in l..=r {
        p.put(x, t, black);
        p.put(x, b, black);
    }
    for y in t..=b {
        p.put(l, y, black);
        p.put(r, y, black);
    }
    let px = |x: f64| l as f64 + (x - x0) / (x1 - x0) * (r - l) as f64;
    let py = |y: f64| b as f64 - (y - y0) / (y1 - y0) * (b - t) as f64;
    for (s, c) in series {
        let mut prev: Option<(f64, f64)> = None;
        for &(x, y) in s.iter() {
            let y = ty(y);
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            let cur = (px(x), py(y));
            if let Some(pr) = prev {
                let steps = ((cur.0 - pr.0).abs().max((cur.1 - pr.1).abs()) as usize).max(1);
                for i in 0..=steps {
                    let f = i as f64 / steps as f64;
                    p.put(
                        (pr.0 + (cur.0 - pr.0) * f).round() as usize,
                        (pr.1 + (cur.1 - pr.1) * f).round() as usize,
                        *c,
                    );
                }
            } else {
                p.put(cur.0.round() as usize, cur.1.round() as usize, *c);
            }
            prev = Some(cur);
        }
    }
    let lab = |v: f64| {
        if log_y {
            format!("{:.3}", 10f64.powf(v))
        } else {
            format!("{v:.3}")
        }
    };
    p.text(1, t, &lab(y1), 1, black);
    p.text(1, b - 5, &lab(y0), 1, black);
    p.text(l, b + 6, &format!("{x0:.0}"), 1, black);
    let xl = format!("{x1:.0}");
    p.text(r.saturating_sub(4 * xl.len()), b + 6, &xl, 1, black);
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_ends_and_depth_picture_layout() {
        assert!(turbo(0.2)[2] > turbo(0.2)[0]); // blue far end
        assert!(turbo(0.9)[0] > turbo(0.9)[2]); // red near end
        let d = [1.0, 2.0, 0.0, f32::NAN];
        let p = depth_picture(2, 2, &d, (1.0, 2.0));
        assert_eq!(p.width, 2);
        assert!(p.height > 2);
        assert_eq!(&p.rgb[6..9], &[0, 0, 0]); // no value is black
        assert_eq!(&p.rgb[0..3], &turbo(1.0)); // near
        assert_eq!(depth_range(&[0.0, f32::NAN]), None);
    }

    /// Lower case is drawn as capitals ("estimate" was drawn "ESTImATE"); only an
    /// 'm' after a digit is the small metre glyph.
    #[test]
    fn text_capitals_and_the_metre_unit() {
        let draw = |t: &str| {
            let mut p = Picture::new(4 * t.len(), 5);
            p.text(0, 0, t, 1, [255, 255, 255]);
            p.rgb
        };
        assert_eq!(draw("estimate"), draw("ESTIMATE"));
        assert_eq!(draw("am"), draw("AM"));
        assert_ne!(draw("2m"), draw("2M"));
    }
}
