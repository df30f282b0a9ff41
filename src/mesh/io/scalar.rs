//! Binary scalar types of PLY and VTK legacy files and a bounds-checked byte cursor, so the
//! binary readers never index past the end and always know the byte offset of a problem.

/// A numeric type a binary (or ASCII) body stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// PLY names (`char`, `uchar`, ..., `float64`).
    pub(super) fn from_ply(name: &[u8]) -> Option<Scalar> {
        Some(match name {
            b"char" | b"int8" => Scalar::I8,
            b"uchar" | b"uint8" => Scalar::U8,
            b"short" | b"int16" => Scalar::I16,
            b"ushort" | b"uint16" => Scalar::U16,
            b"int" | b"int32" => Scalar::I32,
            b"uint" | b"uint32" => Scalar::U32,
            b"float" | b"float32" => Scalar::F32,
            b"double" | b"float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// VTK legacy names (`float`, `double`, `int`, `vtktypeint64`, ...), case-insensitive.
    pub(super) fn from_vtk(name: &[u8]) -> Option<Scalar> {
        Some(match name.to_ascii_lowercase().as_slice() {
            b"char" | b"signed_char" => Scalar::I8,
            b"unsigned_char" | b"bit" => Scalar::U8,
            b"short" => Scalar::I16,
            b"unsigned_short" => Scalar::U16,
            b"int" | b"vtktypeint32" => Scalar::I32,
            b"unsigned_int" | b"vtktypeuint32" => Scalar::U32,
            b"long" | b"vtkidtype" | b"vtktypeint64" => Scalar::I64,
            b"unsigned_long" | b"vtktypeuint64" => Scalar::U64,
            b"float" => Scalar::F32,
            b"double" => Scalar::F64,
            _ => return None,
        })
    }

    /// Bytes per value.
    pub(super) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    pub(super) fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Decodes one value from exactly `self.size()` bytes.
    pub(super) fn decode(self, b: &[u8], big_endian: bool) -> Value {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }
            }};
        }
        match self {
            Scalar::I8 => Value::Int(b[0] as i8 as i64),
            Scalar::U8 => Value::Int(b[0] as i64),
            Scalar::I16 => Value::Int(get!(i16, 2) as i64),
            Scalar::U16 => Value::Int(get!(u16, 2) as i64),
            Scalar::I32 => Value::Int(get!(i32, 4) as i64),
            Scalar::U32 => Value::Int(get!(u32, 4) as i64),
            Scalar::I64 => Value::Int(get!(i64, 8)),
            // Values above i64::MAX are no valid count or index anyway; saturate so they fail
            // the range checks instead of wrapping to a small number.
            Scalar::U64 => Value::Int(i64::try_from(get!(u64, 8)).unwrap_or(i64::MAX)),
            Scalar::F32 => Value::Float(get!(f32, 4) as f64),
            Scalar::F64 => Value::Float(get!(f64, 8)),
        }
    }
}

/// A decoded scalar: integers stay exact, floats stay floats.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Value {
    Int(i64),
    Float(f64),
}

impl Value {
    pub(super) fn as_f64(self) -> f64 {
        match self {
            Value::Int(i) => i as f64,
            Value::Float(x) => x,
        }
    }
}

/// A read position in a byte slice; every read is bounds-checked.
pub(super) struct Cursor<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) pos: usize,
}

impl<'a> Cursor<'a> {
    pub(super) fn new(bytes: &'a [u8], pos: usize) -> Self {
        Self { bytes, pos }
    }

    /// The next `n` bytes, or `None` (position unchanged) when fewer remain.
    pub(super) fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }

    /// One binary scalar.
    pub(super) fn scalar(&mut self, t: Scalar, big_endian: bool) -> Option<Value> {
        self.take(t.size()).map(|b| t.decode(b, big_endian))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_both_endians() {
        assert_eq!(Scalar::I32.decode(&[0, 0, 1, 2], true), Value::Int(258));
        assert_eq!(Scalar::I32.decode(&[2, 1, 0, 0], false), Value::Int(258));
        assert_eq!(Scalar::I8.decode(&[0xff], false), Value::Int(-1));
        assert_eq!(
            Scalar::F64.decode(&1.5f64.to_be_bytes(), true),
            Value::Float(1.5)
        );
        assert_eq!(
            Scalar::U64.decode(&u64::MAX.to_le_bytes(), false),
            Value::Int(i64::MAX)
        );
    }

    #[test]
    fn cursor_never_reads_past_the_end() {
        let mut c = Cursor::new(&[1, 2, 3], 1);
        assert_eq!(c.take(3), None);
        assert_eq!(c.take(2), Some(&[2u8, 3][..]));
        assert_eq!(c.take(usize::MAX), None);
        assert_eq!(c.take(1), None);
    }
}
