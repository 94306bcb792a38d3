//! The pickled form of WiLoR-mini's `predict()` output (`pickle.dump(outputs, f)`), read without
//! Python: a pickle of plain containers (lists, dicts, tuples, strings, numbers) and numpy arrays
//! becomes the JSON value the JSON reader takes ([`super::wilor`]), arrays as nested lists.
//!
//! A pickle is a program for a small stack machine; this is that machine for protocols 2 to 5
//! with only the operations such data needs, and only the callables numpy's arrays are rebuilt
//! with, interpreted as data — nothing is ever called:
//! - `numpy.core.multiarray._reconstruct` (or `numpy._core.multiarray._reconstruct`, numpy 2) of
//!   `numpy.ndarray`, then `BUILD` with the state `(version, shape, dtype, is_fortran, raw bytes)`
//!   (numpy's `ndarray.__reduce__`/`__setstate__`);
//! - `numpy.dtype(name, align, copy)` and its `BUILD` state `(version, byte order, …)`;
//! - `numpy.core.multiarray.scalar(dtype, bytes)` (a numpy scalar such as `np.float32(1.0)`);
//! - `_codecs.encode(text, 'latin1')`, which protocol 2 uses for `bytes`.
//!
//! Any other global is an error naming it. Numeric dtypes `b1 i1–i8 u1–u8 f2? f4 f8` are read
//! (little or big endian; no `f2`); the raw bytes must match the shape. Everything is bounded by
//! the file: each opcode reads what it needs from the bytes there, and the object count cannot
//! exceed the number of opcodes.

use serde_json::Value;

#[derive(Clone, Debug)]
enum Obj {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<usize>),
    Tuple(Vec<usize>),
    Dict(Vec<(usize, usize)>),
    Global(String),
    /// A dtype: its kind and size (`f4`), little endian unless `BUILD` says `>`.
    Dtype {
        name: String,
        big: bool,
    },
    /// An array being rebuilt or built: shape, dtype handle, Fortran order, raw bytes.
    Array {
        shape: Vec<usize>,
        dtype: Option<usize>,
        fortran: bool,
        data: Vec<u8>,
    },
    /// A numpy scalar: dtype handle and raw bytes.
    Scalar {
        dtype: usize,
        data: Vec<u8>,
    },
}

const RECONSTRUCT: [&str; 2] = ["numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct"];
const SCALAR: [&str; 2] = ["numpy.core.multiarray.scalar", "numpy._core.multiarray.scalar"];

struct Machine<'a> {
    bytes: &'a [u8],
    at: usize,
    objects: Vec<Obj>,
    stack: Vec<usize>,
    marks: Vec<usize>,
    memo: std::collections::HashMap<u64, usize>,
}

impl<'a> Machine<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or("the pickle ends early")?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn uint(&mut self, n: usize) -> Result<u64, String> {
        let mut v = 0u64;
        for (i, b) in self.take(n)?.iter().enumerate() {
            v |= u64::from(*b) << (8 * i);
        }
        Ok(v)
    }

    fn len(&mut self, n: usize) -> Result<usize, String> {
        let v = self.uint(n)?;
        usize::try_from(v)
            .ok()
            .filter(|&l| l <= self.bytes.len())
            .ok_or_else(|| "a length past the end of the pickle".into())
    }

    fn push(&mut self, o: Obj) {
        self.objects.push(o);
        self.stack.push(self.objects.len() - 1);
    }

    fn pop(&mut self) -> Result<usize, String> {
        self.stack.pop().ok_or_else(|| "the pickle pops an empty stack".into())
    }

    fn top(&self) -> Result<usize, String> {
        self.stack.last().copied().ok_or_else(|| "the pickle reads an empty stack".into())
    }

    /// The items since the last mark, removing them and the mark.
    fn pop_mark(&mut self) -> Result<Vec<usize>, String> {
        let m = self.marks.pop().ok_or("the pickle has no mark to pop to")?;
        if m > self.stack.len() {
            return Err("the pickle's mark is above the stack".into());
        }
        Ok(self.stack.split_off(m))
    }

    fn text(&mut self, n: usize) -> Result<(), String> {
        let len = self.len(n)?;
        let s = std::str::from_utf8(self.take(len)?).map_err(|_| "a string that is not UTF-8")?;
        self.push(Obj::Str(s.to_owned()));
        Ok(())
    }

    fn global(&self, module: &str, name: &str) -> Result<Obj, String> {
        let full = format!("{module}.{name}");
        let known = RECONSTRUCT.contains(&full.as_str())
            || SCALAR.contains(&full.as_str())
            || matches!(full.as_str(), "numpy.ndarray" | "numpy.dtype" | "_codecs.encode");
        if known {
            Ok(Obj::Global(full))
        } else {
            Err(format!("the pickle calls {full}, which is not numpy array data"))
        }
    }

    fn str_of(&self, h: usize) -> Option<&str> {
        match &self.objects[h] {
            Obj::Str(s) => Some(s),
            _ => None,
        }
    }

    fn reduce(&mut self, f: usize, args: usize) -> Result<Obj, String> {
        let Obj::Global(name) = &self.objects[f] else {
            return Err("REDUCE of something not callable".into());
        };
        let Obj::Tuple(args) = self.objects[args].clone() else {
            return Err("REDUCE without an argument tuple".into());
        };
        let name = name.clone();
        if RECONSTRUCT.contains(&name.as_str()) {
            return Ok(Obj::Array { shape: Vec::new(), dtype: None, fortran: false, data: Vec::new() });
        }
        match name.as_str() {
            "numpy.dtype" => {
                let n =
                    args.first().and_then(|&a| self.str_of(a)).ok_or("numpy.dtype without a type name")?;
                Ok(Obj::Dtype { name: n.to_owned(), big: false })
            }
            "_codecs.encode" => {
                let s =
                    args.first().and_then(|&a| self.str_of(a)).ok_or("_codecs.encode without a string")?;
                // latin-1: each char is one byte.
                s.chars()
                    .map(|c| {
                        u8::try_from(u32::from(c))
                            .map_err(|_| "_codecs.encode of a non-latin-1 string".to_owned())
                    })
                    .collect::<Result<Vec<u8>, _>>()
                    .map(Obj::Bytes)
            }
            n if SCALAR.contains(&n) => match (args.first(), args.get(1).map(|&b| &self.objects[b])) {
                (Some(&dtype), Some(Obj::Bytes(data))) => Ok(Obj::Scalar { dtype, data: data.clone() }),
                _ => Err("numpy scalar without dtype and bytes".into()),
            },
            other => Err(format!("the pickle calls {other}, which is not numpy array data")),
        }
    }

    fn build(&mut self, target: usize, state: usize) -> Result<(), String> {
        let Obj::Tuple(items) = self.objects[state].clone() else {
            return Err("BUILD with a state that is not a tuple".into());
        };
        match &self.objects[target] {
            Obj::Dtype { name, .. } => {
                let big = items.get(1).and_then(|&h| self.str_of(h)) == Some(">");
                let name = name.clone();
                self.objects[target] = Obj::Dtype { name, big };
                Ok(())
            }
            Obj::Array { .. } => {
                let [_, shape, dtype, fortran, data] = items[..] else {
                    return Err(format!("an array state of {} items, not numpy's 5", items.len()));
                };
                let Obj::Tuple(dims) = &self.objects[shape] else {
                    return Err("an array shape that is not a tuple".into());
                };
                let shape = dims
                    .iter()
                    .map(|&d| match self.objects[d] {
                        Obj::Int(n) if n >= 0 => Ok(n as usize),
                        _ => Err("an array dimension that is not a count".to_owned()),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let fortran = matches!(self.objects[fortran], Obj::Bool(true));
                let data = match &self.objects[data] {
                    Obj::Bytes(b) => b.clone(),
                    Obj::Str(s) => s.chars().map(|c| c as u32 as u8).collect(),
                    _ => return Err("array data that is not bytes (an object array?)".into()),
                };
                self.objects[target] = Obj::Array { shape, dtype: Some(dtype), fortran, data };
                Ok(())
            }
            _ => Err("BUILD of something that is not a numpy array or dtype".into()),
        }
    }

    fn run(&mut self) -> Result<usize, String> {
        loop {
            let op = self.take(1)?[0];
            match op {
                0x80 => {
                    let v = self.take(1)?[0];
                    if !(2..=5).contains(&v) {
                        return Err(format!("pickle protocol {v}; 2 to 5 are read"));
                    }
                }
                0x95 => {
                    self.uint(8)?;
                }
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b']' => self.push(Obj::List(Vec::new())),
                b'}' => self.push(Obj::Dict(Vec::new())),
                b')' => self.push(Obj::Tuple(Vec::new())),
                b'N' => self.push(Obj::None),
                0x88 => self.push(Obj::Bool(true)),
                0x89 => self.push(Obj::Bool(false)),
                b'K' => {
                    let v = self.uint(1)? as i64;
                    self.push(Obj::Int(v));
                }
                b'M' => {
                    let v = self.uint(2)? as i64;
                    self.push(Obj::Int(v));
                }
                b'J' => {
                    let v = self.uint(4)? as u32 as i32;
                    self.push(Obj::Int(i64::from(v)));
                }
                0x8a => {
                    let n = self.len(1)?;
                    let b = self.take(n)?;
                    if n > 8 {
                        return Err("an integer wider than 64 bits".into());
                    }
                    let mut v: i64 = 0;
                    for (i, byte) in b.iter().enumerate() {
                        v |= i64::from(*byte) << (8 * i);
                    }
                    if n > 0 && n < 8 && b[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.push(Obj::Int(v));
                }
                b'G' => {
                    let b: [u8; 8] = self.take(8)?.try_into().map_err(|_| "short float")?;
                    self.push(Obj::Float(f64::from_be_bytes(b)));
                }
                0x8c => self.text(1)?,
                b'X' => self.text(4)?,
                0x8d => self.text(8)?,
                b'C' | b'B' | 0x8e => {
                    let n = self.len(match op {
                        b'C' => 1,
                        b'B' => 4,
                        _ => 8,
                    })?;
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Bytes(b));
                }
                b'U' | b'T' => {
                    let n = self.len(if op == b'U' { 1 } else { 4 })?;
                    let s: String = self.take(n)?.iter().map(|&b| char::from(b)).collect();
                    self.push(Obj::Str(s));
                }
                0x94 => {
                    let h = self.top()?;
                    let k = self.memo.len() as u64;
                    self.memo.insert(k, h);
                }
                b'q' | b'r' => {
                    let k = self.uint(if op == b'q' { 1 } else { 4 })?;
                    let h = self.top()?;
                    self.memo.insert(k, h);
                }
                b'h' | b'j' => {
                    let k = self.uint(if op == b'h' { 1 } else { 4 })?;
                    let h =
                        *self.memo.get(&k).ok_or_else(|| format!("memo {k} read before it is written"))?;
                    self.stack.push(h);
                }
                b'c' => {
                    let line = |m: &mut Self| -> Result<String, String> {
                        let rest = &m.bytes[m.at..];
                        let end =
                            rest.iter().position(|&b| b == b'\n').ok_or("a GLOBAL without its newline")?;
                        let s = String::from_utf8_lossy(&rest[..end]).into_owned();
                        m.at += end + 1;
                        Ok(s)
                    };
                    let (module, name) = (line(self)?, line(self)?);
                    let g = self.global(&module, &name)?;
                    self.push(g);
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Some(m), Some(n)) = (self.str_of(module), self.str_of(name)) else {
                        return Err("STACK_GLOBAL of something that is not two strings".into());
                    };
                    let g = self.global(m, n)?;
                    self.push(g);
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let o = self.reduce(f, args)?;
                    self.push(o);
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?;
                    self.build(target, state)?;
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    if self.stack.len() < n {
                        return Err("a TUPLE of more items than the stack holds".into());
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push(Obj::Tuple(items));
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::List(items));
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::Dict(items.chunks_exact(2).map(|p| (p[0], p[1])).collect()));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    let Obj::List(items) = &mut self.objects[l] else {
                        return Err("APPEND to something not a list".into());
                    };
                    items.push(v);
                }
                b'e' => {
                    let vs = self.pop_mark()?;
                    let l = self.top()?;
                    let Obj::List(items) = &mut self.objects[l] else {
                        return Err("APPENDS to something not a list".into());
                    };
                    items.extend(vs);
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    let Obj::Dict(items) = &mut self.objects[d] else {
                        return Err("SETITEM on something not a dict".into());
                    };
                    items.push((k, v));
                }
                b'u' => {
                    let kv = self.pop_mark()?;
                    let d = self.top()?;
                    let Obj::Dict(items) = &mut self.objects[d] else {
                        return Err("SETITEMS on something not a dict".into());
                    };
                    items.extend(kv.chunks_exact(2).map(|p| (p[0], p[1])));
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let h = self.top()?;
                    self.stack.push(h);
                }
                other => {
                    return Err(format!("pickle opcode 0x{other:02x} at byte {} is not read", self.at - 1));
                }
            }
        }
    }

    /// Decodes raw bytes of `dtype` as f64s (bool and integers widened).
    fn numbers(&self, dtype: usize, data: &[u8]) -> Result<Vec<f64>, String> {
        let Obj::Dtype { name, big } = &self.objects[dtype] else {
            return Err("an array without a dtype".into());
        };
        let (kind, size) = name.split_at(1);
        let size: usize = size.parse().map_err(|_| format!("dtype {name:?} is not numeric"))?;
        if !matches!((kind, size), ("f", 4 | 8) | ("i" | "u", 1 | 2 | 4 | 8) | ("b", 1)) {
            return Err(format!("dtype {name:?} is not read (float32/64, integers, bool)"));
        }
        if !data.len().is_multiple_of(size) {
            return Err(format!("{} bytes of {name}", data.len()));
        }
        Ok(data
            .chunks_exact(size)
            .map(|c| {
                let mut b = [0u8; 8];
                if *big {
                    for (i, &x) in c.iter().rev().enumerate() {
                        b[i] = x;
                    }
                } else {
                    b[..size].copy_from_slice(c);
                }
                let u = u64::from_le_bytes(b);
                match (kind, size) {
                    ("f", 4) => f64::from(f32::from_bits(u as u32)),
                    ("f", _) => f64::from_bits(u),
                    ("i", n) => {
                        let shift = 64 - 8 * n as u32;
                        (((u << shift) as i64) >> shift) as f64
                    }
                    _ => u as f64,
                }
            })
            .collect())
    }

    fn json(&self, h: usize, depth: usize) -> Result<Value, String> {
        if depth > 64 {
            return Err("the pickle nests too deeply".into());
        }
        Ok(match &self.objects[h] {
            Obj::None => Value::Null,
            Obj::Bool(b) => Value::Bool(*b),
            Obj::Int(i) => Value::from(*i),
            Obj::Float(f) => number(*f),
            Obj::Str(s) => Value::String(s.clone()),
            Obj::Bytes(_) => return Err("raw bytes outside an array".into()),
            Obj::List(items) | Obj::Tuple(items) => {
                Value::Array(items.iter().map(|&i| self.json(i, depth + 1)).collect::<Result<_, _>>()?)
            }
            Obj::Dict(items) => {
                let mut m = serde_json::Map::new();
                for &(k, v) in items {
                    let key = self.str_of(k).ok_or("a dict key that is not a string")?.to_owned();
                    m.insert(key, self.json(v, depth + 1)?);
                }
                Value::Object(m)
            }
            Obj::Global(g) => return Err(format!("{g} outside a call")),
            Obj::Dtype { name, .. } => Value::String(name.clone()),
            Obj::Scalar { dtype, data } => {
                let v = self.numbers(*dtype, data)?;
                if v.len() != 1 {
                    return Err("a numpy scalar of more than one value".into());
                }
                number(v[0])
            }
            Obj::Array { shape, dtype, fortran, data } => {
                let dtype = dtype.ok_or("an array that was never built")?;
                let v = self.numbers(dtype, data)?;
                let n =
                    shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or("an array too large")?;
                if v.len() != n {
                    return Err(format!("an array of shape {shape:?} with {} values", v.len()));
                }
                if *fortran && shape.iter().filter(|&&d| d > 1).count() > 1 {
                    return Err("a Fortran-order array is not read".into());
                }
                nest(shape, &v)
            }
        })
    }
}

/// A JSON number, or the string `"NaN"`/`"Infinity"` the JSON reader reports as non-finite.
fn number(f: f64) -> Value {
    serde_json::Number::from_f64(f).map_or_else(
        || {
            Value::String(
                if f.is_nan() {
                    "NaN"
                } else if f > 0.0 {
                    "Infinity"
                } else {
                    "-Infinity"
                }
                .into(),
            )
        },
        Value::Number,
    )
}

/// Row-major values as nested lists of `shape`.
fn nest(shape: &[usize], v: &[f64]) -> Value {
    match shape {
        [] => number(v.first().copied().unwrap_or(f64::NAN)),
        [_] => Value::Array(v.iter().map(|&x| number(x)).collect()),
        [n, rest @ ..] => {
            let step = rest.iter().product::<usize>();
            Value::Array((0..*n).map(|i| nest(rest, &v[i * step..(i + 1) * step])).collect())
        }
    }
}

/// The JSON value of a pickle of containers and numpy arrays.
pub fn pickle_to_json(bytes: &[u8]) -> Result<Value, String> {
    let mut m = Machine {
        bytes,
        at: 0,
        objects: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: std::collections::HashMap::new(),
    };
    let top = m.run()?;
    m.json(top, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixtures_pickle_reads_as_its_json() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/native/scene");
        let from_pickle = pickle_to_json(&std::fs::read(dir.join("wilor.pkl")).unwrap()).unwrap();
        let json: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("wilor.json")).unwrap()).unwrap();
        // float32 arrays widened to f64 are the values json.dump wrote from them (serde_json's
        // float parsing is not correctly rounded, hence the last-digit tolerance).
        fn same(a: &Value, b: &Value) -> bool {
            match (a, b) {
                (Value::Number(x), Value::Number(y)) => {
                    let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                    (x - y).abs() <= 1e-12 * x.abs().max(1.0)
                }
                (Value::Array(x), Value::Array(y)) => {
                    x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
                }
                (Value::Object(x), Value::Object(y)) => {
                    x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
                }
                _ => a == b,
            }
        }
        assert!(same(&from_pickle, &json), "{from_pickle}\n{json}");
        // Truncated or foreign pickles are errors, never panics.
        let bytes = std::fs::read(dir.join("wilor.pkl")).unwrap();
        for cut in [1, 10, 100, bytes.len() - 1] {
            assert!(pickle_to_json(&bytes[..cut]).is_err());
        }
        let os_system = b"\x80\x04\x8c\x02os\x94\x8c\x06system\x94\x93\x94.";
        assert!(pickle_to_json(os_system).unwrap_err().contains("os.system"));
    }
}
