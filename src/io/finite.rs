//! Finding the non-finite numbers of a value before it is written as JSON.
//!
//! JSON has no NaN or infinity, and `serde_json` writes a non-finite `f32`/`f64` as `null` — the
//! same text as an absent optional value, so a NaN born in a stage would reach `result.json`
//! looking like "not computed". By the time a value is a `serde_json::Value` the difference is
//! gone, so the check runs on the typed value: [`find_non_finite`] serialises it through a
//! serializer that writes nothing and stops at the first float that is not finite, naming its
//! place as a JSON path (`stages[1].output[0].finger_rms_px[1]`). Field names, map keys and enum
//! variants are the ones `serde_json` would write, so the path names the field of the file.

use std::fmt;

use serde::Serialize;
use serde::ser::{self, Impossible};

/// A non-finite number and where it is.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{path}` is {value}, not a finite number")]
pub struct NonFinite {
    /// JSON path from the value's root, `a.b[2].c`; empty for the root itself.
    pub path: String,
    pub value: f64,
}

/// The first non-finite `f32`/`f64` of `value` in serialisation order, with its path prefixed by
/// `root` (`"stages[3].output"`; empty for none). Serialize impls that fail for another reason
/// are taken as holding no number (the writer reports those itself).
pub fn find_non_finite<T: Serialize + ?Sized>(root: &str, value: &T) -> Option<NonFinite> {
    let mut checker = Checker { path: Vec::new() };
    match value.serialize(&mut checker) {
        Err(Found::NonFinite { path, value }) => {
            let path = match (root.is_empty(), path.is_empty() || path.starts_with('[')) {
                (true, _) => path,
                (false, true) => format!("{root}{path}"),
                (false, false) => format!("{root}.{path}"),
            };
            Some(NonFinite { path, value })
        }
        Ok(()) | Err(Found::Other(_)) => None,
    }
}

/// [`find_non_finite`] as a `Result`.
pub fn check_finite<T: Serialize + ?Sized>(root: &str, value: &T) -> Result<(), NonFinite> {
    find_non_finite(root, value).map_or(Ok(()), Err)
}

enum Segment {
    Name(String),
    Index(usize),
}

struct Checker {
    path: Vec<Segment>,
}

impl Checker {
    fn rendered(&self) -> String {
        let mut out = String::new();
        for s in &self.path {
            match s {
                Segment::Name(n) if out.is_empty() => out.push_str(n),
                Segment::Name(n) => {
                    out.push('.');
                    out.push_str(n);
                }
                Segment::Index(i) => out.push_str(&format!("[{i}]")),
            }
        }
        out
    }

    fn float(&self, v: f64) -> Result<(), Found> {
        if v.is_finite() { Ok(()) } else { Err(Found::NonFinite { path: self.rendered(), value: v }) }
    }

    fn nested<T: Serialize + ?Sized>(&mut self, segment: Segment, value: &T) -> Result<(), Found> {
        self.path.push(segment);
        let r = value.serialize(&mut *self);
        self.path.pop();
        r
    }
}

/// What stops the walk: the number found, or a Serialize impl's own error.
#[derive(Debug)]
enum Found {
    NonFinite { path: String, value: f64 },
    Other(String),
}

impl fmt::Display for Found {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite { path, value } => write!(f, "`{path}` is {value}"),
            Self::Other(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Found {}

impl ser::Error for Found {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Self::Other(msg.to_string())
    }
}

/// Sequences, tuples, maps and structs, and the variant name they sit under (if any).
struct Compound<'a> {
    checker: &'a mut Checker,
    next_index: usize,
    key: Option<String>,
    variant: bool,
}

impl<'a> Compound<'a> {
    fn new(checker: &'a mut Checker, variant: Option<&'static str>) -> Self {
        if let Some(v) = variant {
            checker.path.push(Segment::Name(v.to_owned()));
        }
        Self { checker, next_index: 0, key: None, variant: variant.is_some() }
    }

    fn element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        let i = self.next_index;
        self.next_index += 1;
        self.checker.nested(Segment::Index(i), value)
    }

    fn end(self) -> Result<(), Found> {
        if self.variant {
            self.checker.path.pop();
        }
        Ok(())
    }
}

impl<'a> ser::Serializer for &'a mut Checker {
    type Ok = ();
    type Error = Found;
    type SerializeSeq = Compound<'a>;
    type SerializeTuple = Compound<'a>;
    type SerializeTupleStruct = Compound<'a>;
    type SerializeTupleVariant = Compound<'a>;
    type SerializeMap = Compound<'a>;
    type SerializeStruct = Compound<'a>;
    type SerializeStructVariant = Compound<'a>;

    fn serialize_bool(self, _: bool) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_i8(self, _: i8) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_i16(self, _: i16) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_i32(self, _: i32) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_i64(self, _: i64) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_i128(self, _: i128) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_u8(self, _: u8) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_u16(self, _: u16) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_u32(self, _: u32) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_u64(self, _: u64) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_u128(self, _: u128) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_f32(self, v: f32) -> Result<(), Found> {
        self.float(f64::from(v))
    }
    fn serialize_f64(self, v: f64) -> Result<(), Found> {
        self.float(v)
    }
    fn serialize_char(self, _: char) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_str(self, _: &str) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_none(self) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), Found> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), Found> {
        Ok(())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), Found> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        value: &T,
    ) -> Result<(), Found> {
        self.nested(Segment::Name(variant.to_owned()), value)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, None))
    }
    fn serialize_tuple(self, _: usize) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, None))
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, None))
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, Some(variant)))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, None))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, None))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Found> {
        Ok(Compound::new(self, Some(variant)))
    }
}

impl ser::SerializeSeq for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        self.element(value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeTuple for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        self.element(value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeTupleStruct for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        self.element(value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeTupleVariant for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        self.element(value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeMap for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), Found> {
        self.key = Some(key.serialize(KeyName)?);
        Ok(())
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Found> {
        let key = self.key.take().unwrap_or_default();
        self.checker.nested(Segment::Name(key), value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeStruct for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, name: &'static str, value: &T) -> Result<(), Found> {
        self.checker.nested(Segment::Name(name.to_owned()), value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

impl ser::SerializeStructVariant for Compound<'_> {
    type Ok = ();
    type Error = Found;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, name: &'static str, value: &T) -> Result<(), Found> {
        self.checker.nested(Segment::Name(name.to_owned()), value)
    }
    fn end(self) -> Result<(), Found> {
        Compound::end(self)
    }
}

/// A map key as `serde_json` writes it: strings, numbers, booleans, characters and unit variants.
struct KeyName;

impl ser::Serializer for KeyName {
    type Ok = String;
    type Error = Found;
    type SerializeSeq = Impossible<String, Found>;
    type SerializeTuple = Impossible<String, Found>;
    type SerializeTupleStruct = Impossible<String, Found>;
    type SerializeTupleVariant = Impossible<String, Found>;
    type SerializeMap = Impossible<String, Found>;
    type SerializeStruct = Impossible<String, Found>;
    type SerializeStructVariant = Impossible<String, Found>;

    fn serialize_bool(self, v: bool) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_i8(self, v: i8) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_i16(self, v: i16) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_i32(self, v: i32) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_i64(self, v: i64) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_u8(self, v: u8) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_u16(self, v: u16) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_u32(self, v: u32) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_u64(self, v: u64) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_f32(self, v: f32) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_f64(self, v: f64) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_char(self, v: char) -> Result<String, Found> {
        Ok(v.to_string())
    }
    fn serialize_str(self, v: &str) -> Result<String, Found> {
        Ok(v.to_owned())
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<String, Found> {
        Err(ser::Error::custom("a byte-string map key"))
    }
    fn serialize_none(self) -> Result<String, Found> {
        Err(ser::Error::custom("an optional map key"))
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<String, Found> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<String, Found> {
        Err(ser::Error::custom("a unit map key"))
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<String, Found> {
        Ok(name.to_owned())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, variant: &'static str) -> Result<String, Found> {
        Ok(variant.to_owned())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<String, Found> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<String, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_tuple(self, _: usize) -> Result<Self::SerializeTuple, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeStruct, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, Found> {
        Err(ser::Error::custom("a compound map key"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Hand {
        side: &'static str,
        finger_rms_px: [f64; 2],
        curve: Vec<glam::Vec3>,
        maybe: Option<f32>,
    }

    #[derive(Serialize)]
    enum Kind {
        Fit { loss: f64 },
        Pair(f64, f64),
    }

    #[test]
    fn finds_the_first_non_finite_number_and_names_its_path() {
        let ok = Hand { side: "right", finger_rms_px: [1.0, 2.0], curve: vec![glam::Vec3::ONE], maybe: None };
        assert_eq!(find_non_finite("", &ok), None);
        let hands =
            vec![ok, Hand { side: "left", finger_rms_px: [1.0, f64::NAN], curve: vec![], maybe: Some(1.0) }];
        let found = find_non_finite("stages[1].output", &hands).unwrap();
        assert_eq!(found.path, "stages[1].output[1].finger_rms_px[1]");
        assert!(found.value.is_nan());
        let curve = Hand {
            side: "r",
            finger_rms_px: [0.0; 2],
            curve: vec![glam::Vec3::new(0.0, f32::INFINITY, 0.0)],
            maybe: None,
        };
        assert_eq!(find_non_finite("", &curve).unwrap().path, "curve[0][1]");
        let some = Hand { side: "r", finger_rms_px: [0.0; 2], curve: vec![], maybe: Some(f32::NEG_INFINITY) };
        let found = find_non_finite("x", &some).unwrap();
        assert_eq!((found.path.as_str(), found.value), ("x.maybe", f64::NEG_INFINITY));
    }

    #[test]
    fn maps_and_variants_are_named_as_json_writes_them() {
        let mut m = std::collections::BTreeMap::new();
        m.insert("a", 1.0);
        m.insert("z_far_m", f64::INFINITY);
        assert_eq!(find_non_finite("output", &m).unwrap().path, "output.z_far_m");
        assert_eq!(find_non_finite("", &Kind::Fit { loss: f64::NAN }).unwrap().path, "Fit.loss");
        assert_eq!(find_non_finite("k", &[Kind::Pair(0.0, f64::NAN)]).unwrap().path, "k[0].Pair[1]");
        assert_eq!(find_non_finite("top", &f64::NAN).unwrap().path, "top");
        assert!(check_finite("", &serde_json::json!({ "x": 1.5 })).is_ok());
    }
}
