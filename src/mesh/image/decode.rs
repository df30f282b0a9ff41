//! Voxel data to mask: the (possibly gzip-compressed) byte stream after the header is read in
//! fixed chunks, each value scaled and compared with the label, and only the one-bit mask is
//! kept. Every size is bounded before anything is allocated or decompressed: the header's
//! voxel count against `max_voxels`, its byte count against `max_bytes`, and the decoder never
//! yields more than the header promised (a gzip bomb stops there).

use std::io::Read;

use flate2::read::MultiGzDecoder;

use super::mask::Mask;
use super::nrrd::{DataEncoding, DataSpec};
use super::{Header, ImageError, ImageLimits, nifti, nrrd};

/// How many distinct non-zero labels are tallied (for the empty-label message and the report).
const MAX_DISTINCT_LABELS: usize = 64;
/// Read size of the streaming decode.
const CHUNK: usize = 1 << 20;

/// The non-zero values an image holds, up to [`MAX_DISTINCT_LABELS`] of them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelTally {
    /// (value, voxels), in order of first appearance.
    pub values: Vec<(f64, u64)>,
    /// More distinct values than were tallied (a probability map or CT, not labels).
    pub overflow: bool,
}

impl LabelTally {
    #[inline]
    fn add(&mut self, v: f64) {
        if let Some(e) = self.values.iter_mut().find(|e| e.0 == v) {
            e.1 += 1;
        } else if self.values.len() < MAX_DISTINCT_LABELS {
            self.values.push((v, 1));
        } else {
            self.overflow = true;
        }
    }

    /// The labels, ascending.
    pub fn sorted(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.values.iter().map(|e| e.0).collect();
        v.sort_by(f64::total_cmp);
        v
    }
}

/// Checks the header's sizes against the limits; the number of data bytes to read.
fn data_bytes(h: &Header, limits: &ImageLimits) -> Result<u64, ImageError> {
    let voxels = (h.dims[0] as u64)
        .checked_mul(h.dims[1] as u64)
        .and_then(|v| v.checked_mul(h.dims[2] as u64));
    let voxels = match voxels {
        Some(v) if v <= limits.max_voxels => v,
        other => {
            return Err(ImageError::TooLarge {
                what: "voxels",
                got: other.unwrap_or(u64::MAX),
                limit: limits.max_voxels,
            });
        }
    };
    let bytes = voxels
        .checked_mul(h.components as u64)
        .and_then(|v| v.checked_mul(h.scalar.size() as u64))
        .unwrap_or(u64::MAX);
    if bytes > limits.max_bytes {
        return Err(ImageError::TooLarge {
            what: "bytes of voxel data",
            got: bytes,
            limit: limits.max_bytes,
        });
    }
    Ok(bytes)
}

fn gzip_error(e: std::io::Error) -> ImageError {
    ImageError::Compression {
        message: e.to_string(),
    }
}

/// Reads into `buf` until it is full or the stream ends; the bytes read.
fn read_full(r: &mut dyn Read, buf: &mut [u8]) -> Result<usize, ImageError> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(gzip_error(e)),
        }
    }
    Ok(n)
}

/// Discards `n` bytes; false when the stream ends first.
fn skip(r: &mut dyn Read, n: u64) -> Result<bool, ImageError> {
    let copied = std::io::copy(&mut r.take(n), &mut std::io::sink()).map_err(gzip_error)?;
    Ok(copied == n)
}

/// Which voxels a mask takes: `label` exactly, or every non-zero (and non-NaN) value.
#[derive(Debug, Clone, Copy)]
pub struct Select {
    pub label: Option<f64>,
}

/// Streams `expected` bytes of voxel data from `r` into a mask.
fn stream_mask(
    r: &mut dyn Read,
    h: &Header,
    expected: u64,
    select: Select,
) -> Result<(Mask, LabelTally), ImageError> {
    let mut mask = Mask::new(h.dims);
    let mut tally = LabelTally::default();
    let size = h.scalar.size();
    let comps = h.components;
    let mut buf = vec![0u8; CHUNK.min(expected as usize).max(size)];
    let mut carry = 0usize; // bytes of an element split across reads, at the buffer's start
    let mut element = 0usize; // elements decoded so far
    let mut total = 0u64;
    let mut limited = r.take(expected);
    loop {
        let n = read_full(&mut limited, &mut buf[carry..])?;
        total += n as u64;
        let avail = carry + n;
        let whole = avail / size * size;
        for chunk in buf[..whole].chunks_exact(size) {
            let mut v = h.scalar.decode(chunk, h.big_endian);
            if let Some((slope, inter)) = h.scaling {
                v = v * slope + inter;
            }
            if v != 0.0 && !v.is_nan() {
                tally.add(v);
                let take = match select.label {
                    None => true,
                    Some(l) => v == l,
                };
                if take {
                    mask.set_index(element / comps);
                }
            }
            element += 1;
        }
        buf.copy_within(whole..avail, 0);
        carry = avail - whole;
        if n == 0 || total >= expected {
            break;
        }
    }
    if total < expected {
        return Err(ImageError::DataLength {
            expected,
            got: total,
        });
    }
    Ok((mask, tally))
}

/// ASCII NRRD data: whitespace-separated numbers.
fn ascii_mask(
    text: &[u8],
    h: &Header,
    expected_values: u64,
    select: Select,
) -> Result<(Mask, LabelTally), ImageError> {
    let mut mask = Mask::new(h.dims);
    let mut tally = LabelTally::default();
    let mut element = 0u64;
    for tok in text
        .split(|b| b.is_ascii_whitespace() || *b == b',')
        .filter(|t| !t.is_empty())
    {
        if element == expected_values {
            break;
        }
        let v: f64 = std::str::from_utf8(tok)
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| {
                ImageError::bad_header("NRRD", format!("ASCII datum {element} is not a number"))
            })?;
        if v != 0.0 && !v.is_nan() {
            tally.add(v);
            if select.label.is_none_or(|l| v == l) {
                mask.set_index((element / h.components as u64) as usize);
            }
        }
        element += 1;
    }
    if element < expected_values {
        return Err(ImageError::DataLength {
            expected: expected_values,
            got: element,
        });
    }
    Ok((mask, tally))
}

/// A decoded label image: its header, the selected voxels and the labels it holds.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub header: Header,
    pub mask: Mask,
    pub labels: LabelTally,
}

/// NIfTI-1 or -2, plain (`gzip == false`) or a gzip file around it.
pub fn read_nifti(
    bytes: &[u8],
    gzip: bool,
    limits: &ImageLimits,
    select: Select,
) -> Result<Decoded, ImageError> {
    let mut plain: &[u8] = bytes;
    let mut gz;
    let reader: &mut dyn Read = if gzip {
        gz = MultiGzDecoder::new(bytes);
        &mut gz
    } else {
        &mut plain
    };
    let mut head = vec![0u8; nifti::NIFTI2_HEADER];
    let got = read_full(reader, &mut head)?;
    head.truncate(got);
    let (mut header, vox_offset) = nifti::parse(&head)?;
    header.compressed = gzip;
    let expected = data_bytes(&header, limits)?;
    // Part of the data may already be in `head` (NIfTI-1 data starts at 352).
    let (mask, labels) = if (vox_offset as usize) < got {
        let mut rest = (&head[vox_offset as usize..]).chain(reader);
        stream_mask(&mut rest, &header, expected, select)?
    } else {
        if !skip(reader, vox_offset - got as u64)? {
            return Err(ImageError::DataLength { expected, got: 0 });
        }
        stream_mask(reader, &header, expected, select)?
    };
    Ok(Decoded {
        header,
        mask,
        labels,
    })
}

/// NRRD with attached raw, gzip or ASCII data.
pub fn read_nrrd(
    bytes: &[u8],
    limits: &ImageLimits,
    select: Select,
) -> Result<Decoded, ImageError> {
    let (header, spec): (Header, DataSpec) = nrrd::parse(bytes)?;
    let expected = data_bytes(&header, limits)?;
    let data = &bytes[spec.start.min(bytes.len())..];
    let (mask, labels) = match spec.encoding {
        DataEncoding::Raw => {
            let from = if spec.byte_skip == -1 {
                data.len().saturating_sub(expected as usize)
            } else {
                (spec.byte_skip as usize).min(data.len())
            };
            let mut r = &data[from..];
            stream_mask(&mut r, &header, expected, select)?
        }
        DataEncoding::Gzip => {
            let mut gz = MultiGzDecoder::new(data);
            if spec.byte_skip > 0 && !skip(&mut gz, spec.byte_skip as u64)? {
                return Err(ImageError::DataLength { expected, got: 0 });
            }
            stream_mask(&mut gz, &header, expected, select)?
        }
        DataEncoding::Ascii => {
            let values = expected / header.scalar.size() as u64;
            ascii_mask(data, &header, values, select)?
        }
    };
    Ok(Decoded {
        header,
        mask,
        labels,
    })
}
