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
