//! Opening the files a user names without trusting them: every reader of user input goes through
//! here before it opens, allocates or parses anything.
//!
//! - [`regular_file`]: only regular files are opened. A FIFO blocks `open(2)` until a writer
//!   appears and a device never ends, so both are refused by their metadata (which `stat(2)`
//!   reads without blocking), as are directories.
//! - [`relative_inside`]: a path named inside a file (a `scene.json` field, a glTF buffer URI) must
//!   stay inside that file's folder: relative, with no `..` and no root or drive prefix. The check
//!   is lexical; a symbolic link the user placed inside the folder is the user's own naming.
//! - [`read_json_text`]: JSON text of bounded size ([`MAX_JSON_BYTES`]), with a UTF-8 byte-order
//!   mark dropped (Windows editors write one; JSON parsers reject it as "expected value at line 1
//!   column 1").
//! - [`npy`]: `.npy` arrays and `.npz` entries whose header is checked against the bytes that
//!   follow it before anything is allocated.

pub mod npy;

use std::path::{Component, Path, PathBuf};

/// Largest JSON file read (`scene.json`, `edits.json`): 64 MiB, far above any real manifest.
pub const MAX_JSON_BYTES: u64 = 64 << 20;

/// The metadata of `path` when it is a regular file (symbolic links followed); an error of kind
/// `InvalidInput` for a directory, FIFO, socket or device, and the `stat` error otherwise.
pub fn regular_file(path: &Path) -> std::io::Result<std::fs::Metadata> {
    let meta = std::fs::metadata(path)?;
    if meta.is_file() {
        return Ok(meta);
    }
    let kind = if meta.is_dir() { "a directory" } else { "a FIFO, socket or device" };
    Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("not a regular file (it is {kind})")))
}

/// Opens `path` for reading after [`regular_file`] accepted it.
pub fn open_regular(path: &Path) -> std::io::Result<std::fs::File> {
    regular_file(path)?;
    std::fs::File::open(path)
}

/// `text` without a leading UTF-8 byte-order mark.
pub fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// Reads a JSON file as text: a regular file of at most `max_bytes`, valid UTF-8, its byte-order
/// mark dropped.
pub fn read_json_text(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    let meta = regular_file(path)?;
    if meta.len() > max_bytes {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("the file is {} bytes, more than the {max_bytes} a JSON file may have", meta.len()),
        ));
    }
    let mut text = std::fs::read_to_string(path)?;
    if text.starts_with('\u{feff}') {
        text.drain(..'\u{feff}'.len_utf8());
    }
    Ok(text)
}

/// `rel` as a path inside its folder: relative, only normal components (a `.` is dropped), not
/// empty. The error says what is wrong, for a message that also names the file and field.
pub fn relative_inside(rel: &str) -> Result<PathBuf, String> {
    let mut out = PathBuf::new();
    for component in Path::new(rel).components() {
        match component {
            Component::Normal(c) => out.push(c),
            Component::CurDir => {}
            Component::ParentDir => {
                return Err(format!("{rel:?} leaves its folder (`..`): paths must stay inside it"));
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(format!("{rel:?} is absolute: paths must be relative to their folder"));
            }
        }
    }
    if out.as_os_str().is_empty() {
        return Err(format!("{rel:?} names no file"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_relative_paths_inside_the_folder_pass() {
        assert_eq!(relative_inside("a/./b.png"), Ok(PathBuf::from("a/b.png")));
        assert_eq!(relative_inside("mask.png"), Ok(PathBuf::from("mask.png")));
        for bad in ["../x.png", "a/../../x", "a/..", "/etc/passwd", "", ".", "./"] {
            assert!(relative_inside(bad).is_err(), "{bad:?} must be refused");
        }
        assert!(relative_inside("/etc/passwd").unwrap_err().contains("absolute"));
        assert!(relative_inside("../x").unwrap_err().contains(".."));
    }

    #[test]
    fn directories_are_not_regular_files_and_boms_are_dropped() {
        let dir = std::env::temp_dir().join(format!("grasphoi-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = regular_file(&dir).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("directory"), "{e}");
        let json = dir.join("bom.json");
        std::fs::write(&json, "\u{feff}{\"a\": 1}").unwrap();
        assert_eq!(read_json_text(&json, 100).unwrap(), "{\"a\": 1}");
        assert!(read_json_text(&json, 4).unwrap_err().to_string().contains("more than"));
        assert_eq!(strip_bom("\u{feff}x"), "x");
        std::fs::remove_dir_all(&dir).ok();
    }
}
