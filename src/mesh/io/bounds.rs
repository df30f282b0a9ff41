//! Checked arithmetic for the sizes a file announces. A count, shape or offset read from a
//! header becomes an allocation only through these helpers, which refuse negative values,
//! overflow, configured limits, and claims that the bytes actually present cannot back.
//!
//! Every decoder uses them before it reserves memory for what a header says: the mesh readers
//! here, the model importers in `export/`, the image readers. The rule they enforce: memory
//! reserved for a header-given `n` is at most what the remaining input can fill, or a
//! configured limit, whichever is smaller; never `n` itself.

use std::ops::Range;

/// Why an announced size was refused. `what` names the field (`"n_shapes"`, `"the POINTS
/// count"`, `"array scores"`), so the message says which header entry to fix.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoundsError {
    #[error("{what} is negative ({value})")]
    Negative { what: String, value: i128 },
    #[error("{what} is too large to address ({detail})")]
    Overflow { what: String, detail: String },
    #[error("{what} is {count}, more than the limit of {limit}")]
    OverLimit {
        what: String,
        count: u64,
        limit: u64,
    },
    #[error("{what} needs {needed} bytes, but only {available} are present")]
    Short {
        what: String,
        needed: u64,
        available: u64,
    },
}

impl BoundsError {
    /// A stable code: `negative_size`, `size_overflow`, `over_limit`, `truncated`.
    pub fn code(&self) -> &'static str {
        match self {
            BoundsError::Negative { .. } => "negative_size",
            BoundsError::Overflow { .. } => "size_overflow",
            BoundsError::OverLimit { .. } => "over_limit",
            BoundsError::Short { .. } => "truncated",
        }
    }
}

fn overflow(what: &str, detail: String) -> BoundsError {
    BoundsError::Overflow {
        what: what.to_string(),
        detail,
    }
}

/// A decoded signed integer as a count: not negative and addressable.
pub fn count(what: &str, value: i64) -> Result<usize, BoundsError> {
    if value < 0 {
        return Err(BoundsError::Negative {
            what: what.to_string(),
            value: value.into(),
        });
    }
    usize::try_from(value).map_err(|_| overflow(what, format!("{value}")))
}

/// A decoded unsigned integer as a count that fits this machine's `usize`.
pub fn count_u64(what: &str, value: u64) -> Result<usize, BoundsError> {
    usize::try_from(value).map_err(|_| overflow(what, format!("{value}")))
}

/// `n` if it is at most `limit`.
pub fn limit(what: &str, n: usize, limit: usize) -> Result<usize, BoundsError> {
    if n > limit {
        return Err(BoundsError::OverLimit {
            what: what.to_string(),
            count: n as u64,
            limit: limit as u64,
        });
    }
    Ok(n)
}

/// The number of elements of an array of shape `dims` (1 for no dimensions), without overflow.
pub fn product(what: &str, dims: &[usize]) -> Result<usize, BoundsError> {
    dims.iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| overflow(what, format!("shape {dims:?}")))
}

/// `n * item_bytes`, without overflow.
pub fn bytes(what: &str, n: usize, item_bytes: usize) -> Result<usize, BoundsError> {
    n.checked_mul(item_bytes)
        .ok_or_else(|| overflow(what, format!("{n} items of {item_bytes} bytes")))
}

/// The byte range `offset .. offset + len`, if it lies inside an input of `total` bytes.
pub fn span(
    what: &str,
    offset: usize,
    len: usize,
    total: usize,
) -> Result<Range<usize>, BoundsError> {
    let end = offset
        .checked_add(len)
        .ok_or_else(|| overflow(what, format!("offset {offset} + {len} bytes")))?;
    if end > total {
        return Err(BoundsError::Short {
            what: what.to_string(),
            needed: end as u64,
            available: total as u64,
        });
    }
    Ok(offset..end)
}

/// `n` if `n` items of at least `min_item_bytes` each fit in the `available` bytes left, so a
/// header's count is backed by data before anything is reserved for it.
pub fn backed(
    what: &str,
    n: usize,
    min_item_bytes: usize,
    available: usize,
) -> Result<usize, BoundsError> {
    let needed = bytes(what, n, min_item_bytes)?;
    if needed > available {
        return Err(BoundsError::Short {
            what: what.to_string(),
            needed: needed as u64,
            available: available as u64,
        });
    }
    Ok(n)
}

/// How many items to reserve for a header's `n` when each takes at least `min_item_bytes` of the
/// `available` input: never more than the input can fill (a text format's count is checked
/// while reading, so its reservation is only a hint).
pub fn capacity(n: usize, min_item_bytes: usize, available: usize) -> usize {
    n.min(available / min_item_bytes.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_refuse_negative_and_unaddressable_values() {
        assert_eq!(count("n", 7), Ok(7));
        assert_eq!(count("n", -1).unwrap_err().code(), "negative_size");
        assert!(
            count("n", -1)
                .unwrap_err()
                .to_string()
                .contains("n is negative")
        );
        assert_eq!(count_u64("n", 5), Ok(5));
        assert_eq!(limit("faces", 10, 10), Ok(10));
        let e = limit("faces", 11, 10).unwrap_err();
        assert_eq!(e.code(), "over_limit");
        assert_eq!(e.to_string(), "faces is 11, more than the limit of 10");
    }

    #[test]
    fn products_and_byte_sizes_do_not_wrap() {
        assert_eq!(product("a", &[]), Ok(1));
        assert_eq!(product("a", &[3, 4, 5]), Ok(60));
        assert_eq!(product("a", &[1_000_000_000_000, 0]), Ok(0));
        assert_eq!(
            product("a", &[usize::MAX, 2]).unwrap_err().code(),
            "size_overflow"
        );
        assert_eq!(bytes("a", 3, 8), Ok(24));
        assert!(bytes("a", usize::MAX / 4, 8).is_err());
    }

    #[test]
    fn spans_and_backing_are_checked_against_the_bytes_present() {
        assert_eq!(span("x", 4, 4, 8), Ok(4..8));
        assert_eq!(span("x", 8, 0, 8), Ok(8..8));
        assert_eq!(span("x", 5, 4, 8).unwrap_err().code(), "truncated");
        assert_eq!(
            span("x", usize::MAX, 2, 8).unwrap_err().code(),
            "size_overflow"
        );
        assert_eq!(backed("pts", 10, 12, 120), Ok(10));
        let e = backed("pts", 11, 12, 120).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pts needs 132 bytes, but only 120 are present"
        );
        assert!(backed("pts", usize::MAX, 12, 120).is_err());
        assert_eq!(capacity(1_000_000_000_000, 24, 240), 10);
        assert_eq!(capacity(3, 24, 240), 3);
        assert_eq!(capacity(5, 0, 2), 2);
    }
}
