//! Image-space metrics: visible-object 2D IoU and projected-hand coverage.

pub use crate::raster::{Mask, MaskError};

/// |A ∩ B| / |A ∪ B|; 1 when both masks are empty (they agree exactly).
pub fn mask_iou(a: &Mask, b: &Mask) -> Result<f64, MaskError> {
    a.check_same_size(b)?;
    let inter = a.overlap(b);
    let union = a.count() + b.count() - inter;
    Ok(if union == 0 { 1.0 } else { inter as f64 / union as f64 })
}

/// Projected-hand coverage |P ∩ S| / |S|: how much of the observed hand region `S` the projected
/// hand `P` explains (paper, "Projected-hand coverage"). `None` when `S` is empty.
pub fn projected_coverage(projected: &Mask, reference: &Mask) -> Result<Option<f64>, MaskError> {
    projected.check_same_size(reference)?;
    let s = reference.count();
    Ok((s > 0).then(|| projected.overlap(reference) as f64 / s as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(w: u32, h: u32, x0: u32, y0: u32, x1: u32, y1: u32) -> Mask {
        let data = (0..h).flat_map(|y| (0..w).map(move |x| x >= x0 && x < x1 && y >= y0 && y < y1)).collect();
        Mask::new(w, h, data).unwrap()
    }

    #[test]
    fn iou_and_coverage_of_rectangles() {
        // 10×10 and a 10×10 shifted by 5 px: overlap 50, union 150.
        let a = rect(40, 40, 0, 0, 10, 10);
        let b = rect(40, 40, 5, 0, 15, 10);
        assert!((mask_iou(&a, &b).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(mask_iou(&a, &a).unwrap(), 1.0);
        assert_eq!(projected_coverage(&a, &b).unwrap(), Some(0.5));
        // Coverage is recall-like: a huge projection covers everything.
        let big = rect(40, 40, 0, 0, 40, 40);
        assert_eq!(projected_coverage(&big, &b).unwrap(), Some(1.0));
        assert_eq!(projected_coverage(&a, &Mask::empty(40, 40)).unwrap(), None);
        assert!(matches!(mask_iou(&a, &Mask::empty(30, 40)), Err(MaskError::SizeMismatch { .. })));
        assert!(matches!(Mask::new(2, 2, vec![true]), Err(MaskError::WrongLength { expected: 4, .. })));
    }
}
