//! NumPy `.npy` arrays, alone ([`NpyFile`]) or as `.npz` entries ([`NpzArchive`]), read so that a
//! hostile header cannot make us allocate: the header is parsed on its own and the payload it
//! describes is checked against the bytes actually there before `ndarray-npy` (which allocates the
//! whole array from the header's shape before reading a byte) is asked to read it.
//!
//! An `.npy` stream is `\x93NUMPY`, a version `(major, minor)`, a little-endian header length
//! (`u16` in version 1, `u32` in 2 and 3), that many bytes of a Python dict literal
//! (`{'descr': '<f4', 'fortran_order': False, 'shape': (480, 640), }`), then the payload:
//! `∏ shape · itemsize` bytes, nothing more. So, before reading:
//! - the header length must fit in the stream (at most [`MAX_HEADER_BYTES`]), and its literal may
//!   nest at most [`MAX_HEADER_NESTING`] brackets deep (the literal parser recurses);
//! - for a plain numeric `descr` (`b1 i u f c` with a byte count, `?`) the payload must be exactly
//!   the stream length minus the header; for any other `descr` (which no reader here accepts, but
//!   whose rejection should say so) there must be at least one byte per element. Either way an
//!   array of `T` then costs at most `size_of::<T>()` bytes per byte of the stream.
//!
//! In an `.npz` archive the stream length is the entry's uncompressed size from the zip
//! directory. That size is only believed when it is consistent with the compressed size: equal
//! for a stored entry, at most [`MAX_DEFLATE_RATIO`] times it for a deflated one (deflate cannot
//! do better than about 1032 : 1). So a 128-byte file can never claim 40 GB.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use ndarray_npy::npy::header::Header;
use ndarray_npy::{ReadNpyError, ReadNpyExt};

/// Largest accepted `.npy` header (the dict literal): 1 MiB (NumPy writes a few hundred bytes).
pub const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Deepest bracket nesting accepted in a header literal (NumPy's own headers nest 2 deep).
pub const MAX_HEADER_NESTING: usize = 16;

/// Largest ratio of an `.npz` entry's uncompressed to compressed size that is believed.
pub const MAX_DEFLATE_RATIO: u64 = 1100;

/// Why an `.npy` array (or `.npz` entry) could not be read.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("zip file error: {0}")]
    Zip(#[from] zip::result::ZipError),
    #[error("not an .npy array: {0}")]
    Header(String),
    #[error(
        "the header describes an array of shape {shape:?} and dtype {descr} ({needed} bytes of data), \
         but {available} bytes follow the header"
    )]
    Size { shape: Vec<usize>, descr: String, needed: String, available: u64 },
    #[error(
        "entry {name:?} claims {size} bytes uncompressed from {compressed} compressed bytes, which \
         its compression cannot produce"
    )]
    EntrySize { name: String, size: u64, compressed: u64 },
    /// `ndarray-npy`'s own error, after the checks passed (a wrong dtype or dimension count).
    #[error("{0}")]
    Read(#[from] ReadNpyError),
}

/// An `.npy` header checked against its stream.
#[derive(Clone, Debug)]
pub struct NpyLayout {
    pub header: Header,
    /// Bytes before the payload (magic, version, length and the literal).
    pub header_bytes: u64,
    /// Bytes of payload.
    pub data_bytes: u64,
}

impl NpyLayout {
    /// The `descr` as written (`<f4`), or its Python form when it is not a string.
    pub fn descr(&self) -> String {
        let d = &self.header.type_descriptor;
        d.as_string().cloned().unwrap_or_else(|| d.to_string())
    }
}

/// Bytes per element of a plain numeric `descr`; `None` for anything else.
fn item_size(header: &Header) -> Option<u64> {
    let s = header.type_descriptor.as_string()?.as_str();
    let s = s.strip_prefix(['<', '>', '|', '=']).unwrap_or(s);
    if s == "?" {
        return Some(1);
    }
    let mut chars = s.chars();
    let kind = chars.next()?;
    let digits = chars.as_str();
    if !matches!(kind, 'b' | 'i' | 'u' | 'f' | 'c') || digits.is_empty() {
        return None;
    }
    digits.parse::<u64>().ok().filter(|&n| n > 0)
}

/// Reads and checks the header at the start of `reader`, a stream of `len` bytes in all; leaves
/// `reader` at the start of the payload.
pub fn read_layout(reader: &mut impl Read, len: u64) -> Result<NpyLayout, NpyError> {
    let bad = |m: &str| NpyError::Header(m.to_owned());
    let mut prefix = [0u8; 10];
    reader.read_exact(&mut prefix[..8]).map_err(|_| bad("shorter than an .npy header"))?;
    if &prefix[..6] != b"\x93NUMPY" {
        return Err(bad("no \\x93NUMPY magic string"));
    }
    let (prefix_len, header_len) = match prefix[6] {
        1 => {
            reader.read_exact(&mut prefix[8..10]).map_err(|_| bad("truncated header length"))?;
            (10u64, u64::from(u16::from_le_bytes([prefix[8], prefix[9]])))
        }
        2 | 3 => {
            let mut n = [0u8; 4];
            reader.read_exact(&mut n).map_err(|_| bad("truncated header length"))?;
            prefix[8..10].copy_from_slice(&n[..2]);
            (12u64, u64::from(u32::from_le_bytes(n)))
        }
        v => return Err(NpyError::Header(format!("unknown format version {v}.{}", prefix[7]))),
    };
    let header_bytes = prefix_len + header_len;
    if header_len > MAX_HEADER_BYTES || header_bytes > len {
        return Err(NpyError::Header(format!(
            "the header claims {header_len} bytes but the stream has {}",
            len.saturating_sub(prefix_len)
        )));
    }
    let mut literal = vec![0u8; header_len as usize];
    reader.read_exact(&mut literal).map_err(|_| bad("truncated header"))?;
    let mut depth = 0usize;
    for &b in &literal {
        match b {
            b'(' | b'[' | b'{' => {
                depth += 1;
                if depth > MAX_HEADER_NESTING {
                    return Err(bad("the header literal nests too deeply"));
                }
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    // `Header::from_reader` re-reads the whole header from memory, its length now known to be sane.
    let mut whole = Vec::with_capacity(header_bytes as usize);
    whole.extend_from_slice(&prefix[..8]);
    if prefix_len == 10 {
        whole.extend_from_slice(&prefix[8..10]);
    } else {
        whole.extend_from_slice(&(header_len as u32).to_le_bytes());
    }
    whole.extend_from_slice(&literal);
    let header = Header::from_reader(&mut whole.as_slice()).map_err(|e| NpyError::Header(e.to_string()))?;
    let available = len - header_bytes;
    let elements = header.shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
    let fits = match (elements, item_size(&header)) {
        (Some(n), Some(size)) => n.checked_mul(size) == Some(available),
        (Some(n), None) => n <= available,
        (None, _) => false,
    };
    if !fits {
        let needed = match (elements, item_size(&header)) {
            (Some(n), Some(size)) => {
                n.checked_mul(size).map_or_else(|| "more than 2⁶⁴".to_owned(), |b| b.to_string())
            }
            (Some(n), None) => format!("at least {n}"),
            (None, _) => "more than 2⁶⁴".to_owned(),
        };
        let layout = NpyLayout { header, header_bytes, data_bytes: available };
        return Err(NpyError::Size {
            shape: layout.header.shape.clone(),
            descr: layout.descr(),
            needed,
            available,
        });
    }
    Ok(NpyLayout { header, header_bytes, data_bytes: available })
}

/// An `.npy` file whose header has been checked; [`NpyFile::read`] reads its array.
#[derive(Debug)]
pub struct NpyFile {
    file: std::fs::File,
    pub layout: NpyLayout,
}

impl NpyFile {
    /// Opens `path` (a regular file only) and checks its header against its length.
    pub fn open(path: &Path) -> Result<Self, NpyError> {
        let file = super::open_regular(path)?;
        let len = file.metadata()?.len();
        let layout = read_layout(&mut std::io::BufReader::new(&file), len)?;
        Ok(Self { file, layout })
    }

    /// Reads the array as `T` (an `ndarray` array type); any number of times, as different types.
    pub fn read<T: ReadNpyExt>(&self) -> Result<T, NpyError> {
        let mut f = &self.file;
        f.seek(SeekFrom::Start(0))?;
        Ok(T::read_npy(std::io::BufReader::new(f))?)
    }
}

/// An `.npz` archive (a zip of `.npy` files, compressed or not) whose entries are read checked.
#[derive(Debug)]
pub struct NpzArchive<R: Read + Seek> {
    zip: zip::ZipArchive<R>,
}

impl<R: Read + Seek> NpzArchive<R> {
    pub fn new(reader: R) -> Result<Self, NpyError> {
        Ok(Self { zip: zip::ZipArchive::new(reader)? })
    }

    /// The array names, each without a single `.npy` suffix (as NumPy lists them).
    pub fn names(&mut self) -> Result<Vec<String>, NpyError> {
        let mut names = Vec::with_capacity(self.zip.len());
        for i in 0..self.zip.len() {
            let file = self.zip.by_index(i)?;
            let name = file.name()?;
            names.push(name.strip_suffix(".npy").unwrap_or(&name).to_owned());
        }
        Ok(names)
    }

    /// The entry index of array `name`: `name` itself, else `name.npy` (NumPy's lookup).
    fn entry_index(&self, name: &str) -> Result<usize, NpyError> {
        self.zip
            .index_for_name(name)
            .or_else(|| self.zip.index_for_name(&format!("{name}.npy")))
            .ok_or(NpyError::Zip(zip::result::ZipError::FileNotFound))
    }

    /// Reads array `name` as `T`, after checking the entry's sizes and its `.npy` header.
    pub fn by_name<T: ReadNpyExt>(&mut self, name: &str) -> Result<T, NpyError> {
        let index = self.entry_index(name)?;
        let mut entry = self.zip.by_index(index)?;
        let entry_name = entry.name()?.into_owned();
        let (size, compressed) = (entry.size(), entry.compressed_size());
        let believable = match entry.compression() {
            zip::CompressionMethod::Stored => size == compressed,
            _ => size <= compressed.saturating_mul(MAX_DEFLATE_RATIO).saturating_add(1024),
        };
        if !believable {
            return Err(NpyError::EntrySize { name: entry_name, size, compressed });
        }
        read_layout(&mut entry, size)?;
        drop(entry);
        Ok(T::read_npy(self.zip.by_index(index)?)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A version-1 `.npy` stream with `literal` as its header and `payload` after it.
    fn npy(literal: &str, payload: &[u8]) -> Vec<u8> {
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(literal.len() as u16).to_le_bytes());
        out.extend_from_slice(literal.as_bytes());
        out.extend_from_slice(payload);
        out
    }

    #[test]
    fn a_header_claiming_more_data_than_there_is_is_refused_before_allocating() {
        let huge = npy("{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 100000), }\n", &[0; 16]);
        let err = read_layout(&mut huge.as_slice(), huge.len() as u64).unwrap_err();
        assert!(matches!(err, NpyError::Size { .. }), "{err}");
        assert!(err.to_string().contains("40000000000 bytes"), "{err}");
        let ok = npy("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }\n", &[0; 16]);
        let layout = read_layout(&mut ok.as_slice(), ok.len() as u64).unwrap();
        assert_eq!((layout.data_bytes, layout.descr().as_str()), (16, "<f4"));
        // One byte too many or too few is refused too (the format has no padding after the data).
        let mut long = ok.clone();
        long.push(0);
        assert!(read_layout(&mut long.as_slice(), long.len() as u64).is_err());
        assert!(read_layout(&mut &ok[..ok.len() - 1], ok.len() as u64 - 1).is_err());
        // Overflowing shapes, zero-sized dtypes and unknown dtypes with too few bytes.
        let overflow = npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 4294967296), }\n",
            &[],
        );
        assert!(read_layout(&mut overflow.as_slice(), overflow.len() as u64).is_err());
        let void = npy("{'descr': '|V0', 'fortran_order': False, 'shape': (1000000000,), }\n", &[]);
        assert!(read_layout(&mut void.as_slice(), void.len() as u64).is_err());
    }

    #[test]
    fn header_lengths_and_nesting_are_bounded() {
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend_from_slice(&u32::MAX.to_le_bytes());
        let err = read_layout(&mut v2.as_slice(), v2.len() as u64).unwrap_err();
        assert!(err.to_string().contains("claims"), "{err}");
        let deep = format!("{}\n", "(".repeat(10_000));
        let nested = npy(&deep, &[]);
        let err = read_layout(&mut nested.as_slice(), nested.len() as u64).unwrap_err();
        assert!(err.to_string().contains("nests"), "{err}");
        assert!(read_layout(&mut &b"PK\x03\x04"[..], 4).is_err());
    }

    #[test]
    fn npz_entries_are_checked_and_read() {
        let mut w = ndarray_npy::NpzWriter::new_compressed(std::io::Cursor::new(Vec::new()));
        w.add_array("a", &ndarray::Array2::<f32>::from_elem((3, 4), 1.5)).unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let mut npz = NpzArchive::new(std::io::Cursor::new(bytes)).unwrap();
        assert_eq!(npz.names().unwrap(), ["a"]);
        let a: ndarray::Array2<f32> = npz.by_name("a").unwrap();
        assert_eq!(a.dim(), (3, 4));
        let wrong: Result<ndarray::Array2<f64>, _> = npz.by_name("a");
        assert!(matches!(wrong, Err(NpyError::Read(ReadNpyError::WrongDescriptor(_)))));
        assert!(matches!(npz.by_name::<ndarray::Array2<f32>>("b"), Err(NpyError::Zip(_))));
    }
}
