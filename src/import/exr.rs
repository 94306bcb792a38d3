//! OpenEXR depth maps, as MoGe-2's `moge infer --maps` writes `depth.exr`: one float32 channel of
//! metric depth, invalid pixels `inf` (microsoft/MoGe `moge/scripts/infer.py` writes it with
//! OpenCV's `cv2.imwrite(…, depth.astype(np.float32), [cv2.IMWRITE_EXR_TYPE,
//! cv2.IMWRITE_EXR_TYPE_FLOAT])`).
//!
//! The channel. OpenCV names a single-channel image's channel `Y` (and a three-channel one's `B`,
//! `G`, `R`), so MoGe's depth is the `Y` channel; other writers use `Z` (OpenEXR's standard depth
//! channel), `depth` or `D`, possibly under a layer prefix (`ViewLayer.Depth.Z`). The first of
//! those names (matched on the part after the last `.`, any case) is the depth; an EXR with none of
//! them (MoGe's `points.exr`: `B`, `G`, `R`) is an error that lists the channels it has.
//!
//! Values: finite and positive are metres; `inf`, NaN, 0 and negative are invalid and become 0,
//! the bundle's invalid depth. Read through the `exr` crate (pure Rust; its default `rayon`
//! feature off): the header is read first and the size checked against the bundle's image limits
//! before any pixel is decoded.

use std::path::Path;

use crate::io::bundle::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE};
use crate::raster::DepthMap;

/// Channel names taken as depth, in order of preference (matched on the last `.` component,
/// ignoring case): OpenCV's single channel, OpenEXR's depth, and the spelled-out names.
pub const DEPTH_CHANNELS: [&str; 4] = ["Y", "Z", "depth", "D"];

/// The depth channel among `names` (its index), by [`DEPTH_CHANNELS`].
pub fn depth_channel(names: &[String]) -> Option<usize> {
    let last = |n: &str| n.rsplit('.').next().unwrap_or(n).to_ascii_lowercase();
    DEPTH_CHANNELS.iter().find_map(|want| names.iter().position(|n| last(n) == want.to_ascii_lowercase()))
}

/// Reads the depth channel of the EXR at `path` as a [`DepthMap`] (metres, 0 = invalid); the
/// error is the problem, for a message that names the file.
pub fn read_exr_depth(path: &Path) -> Result<DepthMap, String> {
    crate::input::regular_file(path).map_err(|e| format!("cannot read: {e}"))?;
    let meta = exr::meta::MetaData::read_from_file(path, false)
        .map_err(|e| format!("not a readable OpenEXR file: {e}"))?;
    let header = meta.headers.first().ok_or("the EXR has no image layer")?;
    let (w, h) = (header.layer_size.width(), header.layer_size.height());
    if w == 0
        || h == 0
        || w > MAX_IMAGE_SIDE as usize
        || h > MAX_IMAGE_SIDE as usize
        || (w as u64) * (h as u64) > MAX_IMAGE_PIXELS
    {
        return Err(format!(
            "depth is {w}×{h}: it must be non-empty and at most {MAX_IMAGE_SIDE} px per side and \
             {MAX_IMAGE_PIXELS} pixels"
        ));
    }
    let names: Vec<String> = header.channels.list.iter().map(|c| c.name.to_string()).collect();
    let Some(index) = depth_channel(&names) else {
        return Err(format!(
            "no depth channel: the EXR has channels {names:?}, none named {DEPTH_CHANNELS:?} \
             (MoGe-2's depth is depth.exr; points.exr holds 3-D points)"
        ));
    };
    if header.channels.list[index].sampling != exr::math::Vec2(1, 1) {
        return Err(format!("channel {:?} is subsampled; a depth map needs every pixel", names[index]));
    }
    let image = exr::image::read::read_first_flat_layer_from_file(path)
        .map_err(|e| format!("cannot decode the EXR: {e}"))?;
    let layer = &image.layer_data;
    let channel = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == names[index])
        .ok_or_else(|| format!("channel {:?} missing from the decoded layer", names[index]))?;
    let size = layer.size;
    if channel.sample_data.len() != size.width() * size.height() {
        return Err(format!(
            "channel {:?} holds {} samples for a {}×{} image",
            names[index],
            channel.sample_data.len(),
            size.width(),
            size.height()
        ));
    }
    let values_m =
        channel.sample_data.values_as_f32().map(|d| if d.is_finite() && d > 0.0 { d } else { 0.0 }).collect();
    Ok(DepthMap { width: size.width() as u32, height: size.height() as u32, values_m })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn the_depth_channel_is_found_by_name_and_rgb_has_none() {
        assert_eq!(depth_channel(&names(&["Y"])), Some(0));
        assert_eq!(depth_channel(&names(&["R", "G", "B", "Z"])), Some(3));
        assert_eq!(depth_channel(&names(&["ViewLayer.Combined.R", "ViewLayer.Depth.Z"])), Some(1));
        assert_eq!(depth_channel(&names(&["depth"])), Some(0));
        assert_eq!(depth_channel(&names(&["B", "G", "R"])), None);
    }

    #[test]
    fn a_written_exr_reads_back_with_invalid_pixels_as_zero() {
        use exr::prelude::*;
        let dir = std::env::temp_dir().join(format!("grasphoi-exr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (w, h) = (5usize, 3usize);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| match i {
                0 => f32::INFINITY,
                1 => f32::NAN,
                2 => 0.0,
                _ => 1.0 + i as f32 / 10.0,
            })
            .collect();
        let write = |name: &str, file: &Path| {
            let channel = AnyChannel::new(name, FlatSamples::F32(depth.clone()));
            let layer = Layer::new(
                (w, h),
                LayerAttributes::default(),
                Encoding::SMALL_LOSSLESS,
                AnyChannels::sort(SmallVec::from_vec(vec![channel])),
            );
            Image::from_layer(layer).write().to_file(file).unwrap();
        };
        let y = dir.join("depth.exr");
        write("Y", &y);
        let d = read_exr_depth(&y).unwrap();
        assert_eq!((d.width, d.height), (5, 3));
        assert_eq!(&d.values_m[..4], &[0.0, 0.0, 0.0, 1.3]);
        assert_eq!(d.valid_count(), w * h - 3);
        let r = dir.join("red.exr");
        write("R", &r);
        let e = read_exr_depth(&r).unwrap_err();
        assert!(e.contains("no depth channel") && e.contains("\"R\""), "{e}");
        std::fs::write(dir.join("junk.exr"), b"not an exr").unwrap();
        assert!(read_exr_depth(&dir.join("junk.exr")).unwrap_err().contains("OpenEXR"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
