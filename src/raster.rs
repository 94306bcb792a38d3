//! Plain image rasters shared by every layer: binary masks and metric depth maps.

/// A binary image mask, row-major, `width × height`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    /// One entry per pixel, row by row from the top-left.
    pub data: Vec<bool>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MaskError {
    #[error("mask data has {len} pixels but {width}×{height} needs {expected}")]
    WrongLength { width: u32, height: u32, len: usize, expected: usize },
    #[error("masks differ in size: {a_width}×{a_height} and {b_width}×{b_height}")]
    SizeMismatch { a_width: u32, a_height: u32, b_width: u32, b_height: u32 },
}

impl Mask {
    pub fn new(width: u32, height: u32, data: Vec<bool>) -> Result<Self, MaskError> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(MaskError::WrongLength { width, height, len: data.len(), expected });
        }
        Ok(Self { width, height, data })
    }

    pub fn empty(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![false; width as usize * height as usize] }
    }

    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }

    pub(crate) fn check_same_size(&self, other: &Self) -> Result<(), MaskError> {
        if (self.width, self.height) == (other.width, other.height) {
            Ok(())
        } else {
            Err(MaskError::SizeMismatch {
                a_width: self.width,
                a_height: self.height,
                b_width: other.width,
                b_height: other.height,
            })
        }
    }

    pub(crate) fn overlap(&self, other: &Self) -> usize {
        self.data.iter().zip(&other.data).filter(|&(&a, &b)| a && b).count()
    }
}

/// A metric depth map, row-major, metres; 0 or non-finite entries are invalid.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub values_m: Vec<f32>,
}

impl DepthMap {
    /// The depth at pixel `(x, y)` when valid (finite and positive).
    pub fn at(&self, x: u32, y: u32) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let d = self.values_m[y as usize * self.width as usize + x as usize];
        (d.is_finite() && d > 0.0).then_some(d)
    }

    /// Number of valid pixels.
    pub fn valid_count(&self) -> usize {
        self.values_m.iter().filter(|d| d.is_finite() && **d > 0.0).count()
    }
}

/// A pixel box `[x0, y0, x1, y1)` (x1, y1 exclusive).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct PixelBox {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelBox {
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }

    pub fn diagonal(&self) -> f64 {
        f64::from(self.width()).hypot(f64::from(self.height()))
    }

    /// Grown by `margin` pixels on every side, clipped to a `width × height` image.
    pub fn grown(&self, margin: u32, width: u32, height: u32) -> Self {
        Self {
            x0: self.x0.saturating_sub(margin),
            y0: self.y0.saturating_sub(margin),
            x1: (self.x1 + margin).min(width),
            y1: (self.y1 + margin).min(height),
        }
    }

    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }
}

impl Mask {
    /// The tight box of the set pixels, `None` when empty.
    pub fn bounding_box(&self) -> Option<PixelBox> {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (k, _) in self.data.iter().enumerate().filter(|(_, on)| **on) {
            let (x, y) = (k as u32 % self.width, k as u32 / self.width);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
        (x0 != u32::MAX).then_some(PixelBox { x0, y0, x1, y1 })
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> bool {
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// Pixel-wise union; `other` must have the same size.
    pub fn union(&self, other: &Self) -> Result<Self, MaskError> {
        self.check_same_size(other)?;
        Ok(Self { data: self.data.iter().zip(&other.data).map(|(a, b)| *a || *b).collect(), ..self.clone() })
    }

    /// Euclidean distance (pixels, between pixel centres) from every pixel to the nearest set
    /// pixel: 0 on the set, infinite everywhere when the mask is empty. Exact, by the two-pass
    /// lower-envelope transform of Felzenszwalb & Huttenlocher (2012).
    pub fn distance_transform(&self) -> Vec<f32> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut f: Vec<f64> = self.data.iter().map(|&b| if b { 0.0 } else { f64::INFINITY }).collect();
        let mut line = Vec::new();
        let mut out = Vec::new();
        for x in 0..w {
            line.clear();
            line.extend((0..h).map(|y| f[y * w + x]));
            edt_1d(&line, &mut out);
            for y in 0..h {
                f[y * w + x] = out[y];
            }
        }
        for y in 0..h {
            line.clear();
            line.extend_from_slice(&f[y * w..(y + 1) * w]);
            edt_1d(&line, &mut out);
            f[y * w..(y + 1) * w].copy_from_slice(&out);
        }
        f.into_iter().map(|d| d.sqrt() as f32).collect()
    }

    /// Pixels within `radius` (Euclidean, pixels) of the set.
    pub fn dilated(&self, radius: f32) -> Self {
        let d = self.distance_transform();
        Self { data: d.iter().map(|&v| v <= radius).collect(), ..self.clone() }
    }

    /// Whether pixel `(x, y)` is within `radius` (Euclidean, pixels) of the set: the pixel of
    /// [`Self::dilated`] (the same distances, so the same answer), found by scanning the pixels
    /// within `radius` instead of transforming the whole image. False outside the image.
    pub fn within(&self, x: u32, y: u32, radius: f32) -> bool {
        if x >= self.width || y >= self.height || radius.is_nan() || radius < 0.0 {
            return false;
        }
        let reach = radius.min(self.width.max(self.height) as f32) as u32;
        let (x0, x1) = (x.saturating_sub(reach), x.saturating_add(reach).min(self.width - 1));
        let (y0, y1) = (y.saturating_sub(reach), y.saturating_add(reach).min(self.height - 1));
        (y0..=y1).any(|yy| {
            let row = &self.data[yy as usize * self.width as usize..][..self.width as usize];
            (x0..=x1).any(|xx| {
                let (dx, dy) = (u64::from(xx.abs_diff(x)), u64::from(yy.abs_diff(y)));
                // As the distance transform has it: the exact squared distance, its root in f64.
                row[xx as usize] && ((dx * dx + dy * dy) as f64).sqrt() as f32 <= radius
            })
        })
    }
}

/// Squared distance transform of one line of sampled costs `f` (0 or ∞ here) into `out`.
fn edt_1d(f: &[f64], out: &mut Vec<f64>) {
    let n = f.len();
    out.clear();
    out.resize(n, f64::INFINITY);
    let finite: Vec<usize> = (0..n).filter(|&q| f[q].is_finite()).collect();
    if finite.is_empty() {
        return;
    }
    // Lower envelope of the parabolas rooted at the finite samples.
    let mut v: Vec<usize> = Vec::with_capacity(finite.len());
    let mut z: Vec<f64> = Vec::with_capacity(finite.len() + 1);
    for &q in &finite {
        let qf = q as f64;
        loop {
            let Some(&p) = v.last() else {
                v.push(q);
                z.push(f64::NEG_INFINITY);
                break;
            };
            let pf = p as f64;
            let s = ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            if s <= *z.last().unwrap_or(&f64::NEG_INFINITY) {
                v.pop();
                z.pop();
            } else {
                v.push(q);
                z.push(s);
                break;
            }
        }
    }
    z.push(f64::INFINITY);
    let mut k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        let qf = q as f64;
        while z[k + 1] < qf {
            k += 1;
        }
        let p = v[k] as f64;
        *o = (qf - p) * (qf - p) + f[v[k]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_transform_matches_brute_force() {
        let (w, h) = (23, 17);
        let mut rng = crate::math::Rng::new(9);
        let data: Vec<bool> = (0..w * h).map(|_| rng.next_f64() < 0.03).collect();
        let m = Mask::new(w, h, data).unwrap();
        let d = m.distance_transform();
        let set: Vec<(f32, f32)> =
            (0..w * h).filter(|&k| m.data[k as usize]).map(|k| ((k % w) as f32, (k / w) as f32)).collect();
        for k in 0..w * h {
            let (x, y) = ((k % w) as f32, (k / w) as f32);
            let brute = set.iter().map(|(a, b)| (a - x).hypot(b - y)).fold(f32::INFINITY, f32::min);
            assert!((d[k as usize] - brute).abs() < 1e-4, "pixel {k}: {} vs {brute}", d[k as usize]);
        }
        assert!(Mask::empty(4, 3).distance_transform().iter().all(|v| v.is_infinite()));
        let b = m.bounding_box().unwrap();
        assert!(set.iter().all(|&(x, y)| b.contains(x as u32, y as u32)));
        assert_eq!(Mask::empty(4, 3).bounding_box(), None);
        let grown = m.dilated(1.5);
        assert!(grown.count() > m.count() && m.data.iter().zip(&grown.data).all(|(a, g)| !a || *g));
    }

    #[test]
    fn within_is_the_dilated_mask_pixel_by_pixel() {
        let (w, h) = (31, 19);
        let mut rng = crate::math::Rng::new(4);
        for density in [0.0, 0.01, 0.05, 0.3] {
            let data: Vec<bool> = (0..w * h).map(|_| rng.next_f64() < density).collect();
            let m = Mask::new(w, h, data).unwrap();
            // Radii on and beside the integer distances (√2, 2, √5, 4, 5), none, and beyond the image.
            for radius in
                [-0.0, 0.0, 0.99, 1.0, 1.41, 2f32.sqrt(), 2.0, 5f32.sqrt(), 4.0, 5.0, 7.5, 40.0, 1e9]
            {
                let grown = m.dilated(radius);
                for k in 0..w * h {
                    let (x, y) = (k % w, k / w);
                    assert_eq!(
                        m.within(x, y, radius),
                        grown.get(x, y),
                        "density {density}, radius {radius}, ({x}, {y})"
                    );
                }
            }
            assert!(!m.within(0, 0, -1.0) && !m.within(0, 0, f32::NAN));
            assert!(!m.within(w, 0, 1e9) && !m.within(0, h, 1e9), "outside the image");
        }
    }
}
