//! Turning results into plain draw data for the renderer: colour maps of per-vertex scalars.
//! Nothing here knows wgpu or egui.

/// An RGBA colour, 8 bits per channel (the renderer's vertex colour).
pub type Rgba8 = [u8; 4];

/// The range of the signed-distance colour map, in mm: ±10 mm saturate.
pub const SIGNED_DISTANCE_RANGE_MM: f64 = 10.0;

/// Diverging colour for a signed distance to the object in mm (negative inside):
/// deep red at −10 mm and below, through white at the surface, to deep blue at +10 mm; farther
/// than +10 mm (outside the CPP band) a neutral grey, so the contact region stands out.
pub fn signed_distance_colour(d_mm: f64) -> Rgba8 {
    const RED: [f64; 3] = [178.0, 24.0, 43.0];
    const WHITE: [f64; 3] = [247.0, 247.0, 247.0];
    const BLUE: [f64; 3] = [33.0, 102.0, 172.0];
    const FAR: Rgba8 = [150, 150, 150, 255];
    if d_mm.is_nan() {
        return [255, 0, 255, 255];
    }
    if d_mm > SIGNED_DISTANCE_RANGE_MM {
        return FAR;
    }
    let t = (d_mm / SIGNED_DISTANCE_RANGE_MM).clamp(-1.0, 1.0);
    let (end, s) = if t < 0.0 { (RED, -t) } else { (BLUE, t) };
    let c = |k: usize| (WHITE[k] + s * (end[k] - WHITE[k])).round() as u8;
    [c(0), c(1), c(2), 255]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_distance_colours_diverge_from_white() {
        assert_eq!(signed_distance_colour(0.0), [247, 247, 247, 255]);
        assert_eq!(signed_distance_colour(-10.0), [178, 24, 43, 255]);
        assert_eq!(signed_distance_colour(-50.0), [178, 24, 43, 255]);
        assert_eq!(signed_distance_colour(10.0), [33, 102, 172, 255]);
        assert_eq!(signed_distance_colour(10.5), [150, 150, 150, 255]);
        let mid = signed_distance_colour(-5.0);
        assert!(mid[0] > mid[1] && mid[1] > 24, "half-way to red: {mid:?}");
    }
}
