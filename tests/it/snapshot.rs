//! Golden-image comparison: the one place that holds image tolerances.
//!
//! Goldens live in `tests/snapshots/{name}.png`. On a mismatch the test fails and leaves
//! `{name}.new.png` (what was rendered) and `{name}.diff.png` (differing pixels in red over a
//! dimmed copy of the golden) beside the golden; both are git-ignored.
//! `UPDATE_SNAPSHOTS=1 cargo test` writes a new golden wherever one is missing or no longer
//! matches (goldens that still match are left untouched).

use std::path::{Path, PathBuf};

use image::{Rgba, RgbaImage};

/// Largest per-channel difference (0..=255) that still counts as the same pixel. Lavapipe is
/// deterministic run to run; this absorbs last-bit rounding differences between Mesa/LLVM builds
/// or the Vulkan and GL backends in shading that does not change what the image shows.
const MAX_CHANNEL_DIFFERENCE_3D: u8 = 8;

/// Largest fraction of pixels allowed to exceed [`MAX_CHANNEL_DIFFERENCE_3D`]: silhouette edges
/// (about one pixel wide, no anti-aliasing) may flip between mesh and background when
/// rasterisation rounding changes; 0.5 % of a 240×180 image is 216 pixels, far fewer than any
/// real change in pose, framing or lighting produces.
const MAX_DIFFERING_FRACTION_3D: f64 = 0.005;

/// The environment variable that turns failures into golden updates.
const UPDATE_ENV: &str = "UPDATE_SNAPSHOTS";

/// How different an image may be from its golden and still pass.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Tolerance {
    /// Per-pixel threshold: the largest difference over R, G, B and A.
    pub max_channel_difference: u8,
    /// Image threshold: fraction of pixels over `max_channel_difference`.
    pub max_differing_fraction: f64,
}

impl Tolerance {
    /// Shaded, depth-tested meshes from the offscreen renderer.
    pub const RENDER_3D: Self = Self {
        max_channel_difference: MAX_CHANNEL_DIFFERENCE_3D,
        max_differing_fraction: MAX_DIFFERING_FRACTION_3D,
    };

    /// The editor window rendered by egui_kittest: text and widgets are exact on lavapipe, the
    /// two 3D views (about half the window) carry the 3D renderer's edge flips, so the same
    /// per-pixel threshold applies over the whole window.
    pub const EDITOR: Self = Self {
        max_channel_difference: MAX_CHANNEL_DIFFERENCE_3D,
        max_differing_fraction: MAX_DIFFERING_FRACTION_3D,
    };
}

pub(crate) fn snapshot_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests").join("snapshots")
}

fn update_requested() -> bool {
    std::env::var(UPDATE_ENV).is_ok_and(|v| matches!(v.trim(), "1" | "true" | "yes"))
}

/// Pixels whose largest channel difference exceeds the threshold, and a picture of them.
struct Comparison {
    num_differing: usize,
    largest_difference: u8,
    diff: RgbaImage,
}

fn compare(expected: &RgbaImage, actual: &RgbaImage, max_channel_difference: u8) -> Comparison {
    let mut num_differing = 0;
    let mut largest_difference = 0;
    let diff = RgbaImage::from_fn(expected.width(), expected.height(), |x, y| {
        let (e, a) = (expected.get_pixel(x, y), actual.get_pixel(x, y));
        let difference = (0..4).map(|c| e[c].abs_diff(a[c])).max().unwrap_or(0);
        largest_difference = largest_difference.max(difference);
        if difference > max_channel_difference {
            num_differing += 1;
            Rgba([255, 0, 0, 255])
        } else {
            let grey = (e.0[..3].iter().map(|&c| u32::from(c)).sum::<u32>() / 9) as u8;
            Rgba([grey, grey, grey, 255])
        }
    });
    Comparison { num_differing, largest_difference, diff }
}

/// Compares `actual` with the golden `tests/snapshots/{name}.png` under `tolerance`, panicking
/// with the numbers and the paths of the written `.new.png`/`.diff.png` on a mismatch.
/// With `UPDATE_SNAPSHOTS=1`, a missing or mismatching golden is (re)written instead.
pub(crate) fn assert_image_matches(name: &str, actual: &RgbaImage, tolerance: &Tolerance) {
    let dir = snapshot_dir();
    let golden_path = dir.join(format!("{name}.png"));
    let new_path = dir.join(format!("{name}.new.png"));
    let diff_path = dir.join(format!("{name}.diff.png"));
    let update = update_requested();
    let write_golden = || {
        std::fs::create_dir_all(&dir).expect("create tests/snapshots");
        actual.save(&golden_path).unwrap_or_else(|e| panic!("cannot write {}: {e}", golden_path.display()));
        remove_if_present(&new_path);
        remove_if_present(&diff_path);
        eprintln!("snapshot {name}: wrote golden {}", golden_path.display());
    };

    if !golden_path.exists() {
        if update {
            write_golden();
            return;
        }
        actual.save(&new_path).unwrap_or_else(|e| panic!("cannot write {}: {e}", new_path.display()));
        panic!(
            "snapshot {name}: no golden at {}; the rendered image is at {}. Look at it, then create \
             the golden with `UPDATE_SNAPSHOTS=1 cargo test` (and commit the PNG)",
            golden_path.display(),
            new_path.display(),
        );
    }

    let expected = image::open(&golden_path)
        .unwrap_or_else(|e| panic!("cannot read golden {}: {e}", golden_path.display()))
        .to_rgba8();
    let failure = if expected.dimensions() != actual.dimensions() {
        Some(format!("size {:?} differs from the golden's {:?}", actual.dimensions(), expected.dimensions()))
    } else {
        let comparison = compare(&expected, actual, tolerance.max_channel_difference);
        let num_pixels = (expected.width() * expected.height()) as usize;
        let fraction = comparison.num_differing as f64 / num_pixels as f64;
        if fraction > tolerance.max_differing_fraction {
            comparison
                .diff
                .save(&diff_path)
                .unwrap_or_else(|e| panic!("cannot write {}: {e}", diff_path.display()));
            Some(format!(
                "{} of {num_pixels} pixels ({:.3} %) differ by more than {} (largest difference {}); \
                 allowed {:.3} %; differences marked in {}",
                comparison.num_differing,
                100.0 * fraction,
                tolerance.max_channel_difference,
                comparison.largest_difference,
                100.0 * tolerance.max_differing_fraction,
                diff_path.display(),
            ))
        } else {
            eprintln!(
                "snapshot {name}: matches ({} pixels over the threshold, largest difference {})",
                comparison.num_differing, comparison.largest_difference
            );
            None
        }
    };

    match failure {
        None => {
            remove_if_present(&new_path);
            remove_if_present(&diff_path);
        }
        Some(_) if update => write_golden(),
        Some(message) => {
            actual.save(&new_path).unwrap_or_else(|e| panic!("cannot write {}: {e}", new_path.display()));
            panic!(
                "snapshot {name} does not match {}: {message}; the new image is at {}. If the change \
                 is intended, rerun with `UPDATE_SNAPSHOTS=1`",
                golden_path.display(),
                new_path.display(),
            );
        }
    }
}

fn remove_if_present(path: &Path) {
    if let Err(e) = std::fs::remove_file(path)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        panic!("cannot remove {}: {e}", path.display());
    }
}

#[test]
fn compare_counts_pixels_over_the_threshold() {
    let expected = RgbaImage::from_pixel(4, 2, Rgba([100, 100, 100, 255]));
    let mut actual = expected.clone();
    actual.put_pixel(0, 0, Rgba([100 + MAX_CHANNEL_DIFFERENCE_3D, 100, 100, 255]));
    actual.put_pixel(1, 0, Rgba([100, 100, 101 + MAX_CHANNEL_DIFFERENCE_3D, 255]));
    let comparison = compare(&expected, &actual, MAX_CHANNEL_DIFFERENCE_3D);
    assert_eq!(comparison.num_differing, 1, "only the pixel over the threshold counts");
    assert_eq!(comparison.largest_difference, MAX_CHANNEL_DIFFERENCE_3D + 1);
    assert_eq!(*comparison.diff.get_pixel(1, 0), Rgba([255, 0, 0, 255]));
}
