//! NIfTI-1 (348-byte) and NIfTI-2 (540-byte) single-file headers, either byte order: the
//! fields a label image needs (dimensions, datatype, scaling, data offset, sform / qform, units).
//!
//! Hand-written rather than the `nifti` crate: that crate reads NIfTI-1 only (TotalSegmentator
//! and nibabel also write NIfTI-2), materialises the whole volume (we stream voxels straight
//! into a one-bit mask), and brings ndarray, an older nalgebra and num for what is two fixed
//! binary layouts read at known offsets.

use super::scalar::Scalar;
use super::transform::{Affine, Frame, qform_affine};
use super::{Header, ImageError, ImageKind};

/// NIfTI-1 and -2 header sizes.
pub const NIFTI1_HEADER: usize = 348;
pub const NIFTI2_HEADER: usize = 540;
/// Extensions between the header and the voxels are skipped, up to this many bytes.
const MAX_EXTENSION_BYTES: u64 = 64 << 20;

const NAME: &str = "NIfTI";

/// Which NIfTI version `head` starts with (and its byte order), if any.
pub fn sniff(head: &[u8]) -> Option<(ImageKind, bool)> {
    let size = |big: bool| -> Option<i32> {
        let b: [u8; 4] = head.get(..4)?.try_into().ok()?;
        Some(if big {
            i32::from_be_bytes(b)
        } else {
            i32::from_le_bytes(b)
        })
    };
    // The size field alone names a file too short to hold its magic (a truncated header).
    let magic = |at: std::ops::Range<usize>, want: &[&[u8; 3]]| match head.get(at) {
        Some(m) => want.iter().any(|w| m == *w),
        None => true,
    };
    for big in [false, true] {
        match size(big)? {
            348 if magic(344..347, &[b"n+1", b"ni1"]) => return Some((ImageKind::Nifti1, big)),
            540 if magic(4..7, &[b"n+2", b"ni2"]) => return Some((ImageKind::Nifti2, big)),
            _ => {}
        }
    }
    None
}

/// Little reader of fixed-offset fields.
struct Fields<'a> {
    b: &'a [u8],
    big: bool,
}

impl Fields<'_> {
    fn arr<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[at..at + N]);
        if self.big {
            a.reverse();
        }
        a
    }
    fn i16(&self, at: usize) -> i16 {
        i16::from_le_bytes(self.arr(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.arr(at))
    }
    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.arr(at))
    }
    fn f32(&self, at: usize) -> f64 {
        f32::from_le_bytes(self.arr(at)) as f64
    }
    fn f64(&self, at: usize) -> f64 {
        f64::from_le_bytes(self.arr(at))
    }
}

/// Field offsets of the two versions; NIfTI-2 widens ints to i64 and floats to f64.
struct Layout {
    wide: bool,
    datatype: usize,
    bitpix: usize,
    dim: usize,
    pixdim: usize,
    vox_offset: usize,
    scl_slope: usize,
    scl_inter: usize,
    qform_code: usize,
    sform_code: usize,
    quatern: usize,
    srow: usize,
    xyzt_units: usize,
}

const V1: Layout = Layout {
    wide: false,
    datatype: 70,
    bitpix: 72,
    dim: 40,
    pixdim: 76,
    vox_offset: 108,
    scl_slope: 112,
    scl_inter: 116,
    qform_code: 252,
    sform_code: 254,
    quatern: 256,
    srow: 280,
    xyzt_units: 123,
};

const V2: Layout = Layout {
    wide: true,
    datatype: 12,
    bitpix: 14,
    dim: 16,
    pixdim: 104,
    vox_offset: 168,
    scl_slope: 176,
    scl_inter: 184,
    qform_code: 344,
    sform_code: 348,
    quatern: 352,
    srow: 400,
    xyzt_units: 500,
};

fn xform_name(code: i64) -> String {
    match code {
        1 => "scanner_anat".into(),
        2 => "aligned_anat".into(),
        3 => "talairach".into(),
        4 => "mni_152".into(),
        5 => "template_other".into(),
        c => format!("code_{c}"),
    }
}

/// Parses a header from the first bytes of the (decompressed) file: the header and the byte
/// offset of the voxel data.
pub fn parse(head: &[u8]) -> Result<(Header, u64), ImageError> {
    let (kind, big) = sniff(head).ok_or_else(|| {
        if head.len() < 4 {
            ImageError::Truncated {
                format: NAME,
                needed: NIFTI1_HEADER as u64,
                got: head.len() as u64,
            }
        } else {
            ImageError::NotAnImage
        }
    })?;
    let (size, layout) = match kind {
        ImageKind::Nifti1 => (NIFTI1_HEADER, &V1),
        _ => (NIFTI2_HEADER, &V2),
    };
    if head.len() < size {
        return Err(ImageError::Truncated {
            format: NAME,
            needed: size as u64,
            got: head.len() as u64,
        });
    }
    let f = Fields { b: head, big };
    let pair = match kind {
        ImageKind::Nifti1 => &head[344..347] == b"ni1",
        _ => &head[4..7] == b"ni2",
    };
    if pair {
        return Err(ImageError::unsupported(
            NAME,
            "this is the header of a .hdr/.img pair; upload the single-file .nii (or .nii.gz)",
        ));
    }
    let int = |at: usize, i: usize| -> i64 {
        if layout.wide {
            f.i64(at + 8 * i)
        } else {
            f.i16(at + 2 * i) as i64
        }
    };
    let real = |at: usize, i: usize| -> f64 {
        if layout.wide {
            f.f64(at + 8 * i)
        } else {
            f.f32(at + 4 * i)
        }
    };
    let code = |at: usize| -> i64 {
        if layout.wide {
            f.i32(at) as i64
        } else {
            f.i16(at) as i64
        }
    };

    // Dimensions: dim[0] axes, dim[1..=3] spatial; anything past the third must be 1.
    let ndim = int(layout.dim, 0);
    if !(1..=7).contains(&ndim) {
        return Err(ImageError::bad_header(
            NAME,
            format!("dim[0] is {ndim}, not a number of axes in 1..=7"),
        ));
    }
    let mut all = Vec::new();
    for i in 1..=ndim as usize {
        let d = int(layout.dim, i);
        if d < 0 {
            return Err(ImageError::bad_header(NAME, format!("dim[{i}] is {d}")));
        }
        all.push(d as u64);
    }
    if all.contains(&0) {
        return Err(ImageError::ZeroSized { dims: all });
    }
    if let Some((i, d)) = all.iter().enumerate().skip(3).find(|(_, d)| **d != 1) {
        return Err(ImageError::unsupported(
            NAME,
            format!(
                "dim[{}] is {d}: a {}-D image; upload one 3-D label volume",
                i + 1,
                all.len()
            ),
        ));
    }
    let axis = |i: usize| all.get(i).copied().unwrap_or(1);
    let dims = [axis(0), axis(1), axis(2)];

    let datatype = f.i16(layout.datatype);
    let scalar = Scalar::from_nifti(datatype).ok_or_else(|| ImageError::BadDatatype {
        format: NAME,
        datatype: datatype.to_string(),
    })?;
    let bitpix = f.i16(layout.bitpix);
    if bitpix as usize != 8 * scalar.size() {
        return Err(ImageError::bad_header(
            NAME,
            format!(
                "bitpix {bitpix} disagrees with datatype {datatype} ({}, {} bits)",
                scalar.name(),
                8 * scalar.size()
            ),
        ));
    }

    let raw_offset = if layout.wide {
        f.i64(layout.vox_offset) as f64
    } else {
        f.f32(layout.vox_offset)
    };
    let vox_offset = if raw_offset == 0.0 {
        // Some writers leave it zero for single files; the data then follows the extender.
        (size + 4) as f64
    } else {
        raw_offset
    };
    if !(vox_offset.is_finite()
        && vox_offset.fract() == 0.0
        && vox_offset >= size as f64
        && vox_offset <= (size as u64 + MAX_EXTENSION_BYTES) as f64)
    {
        return Err(ImageError::bad_header(
            NAME,
            format!("vox_offset {raw_offset} is not a byte offset after the header"),
        ));
    }

    let slope = real(layout.scl_slope, 0);
    let inter = real(layout.scl_inter, 0);
    let inter = if inter.is_finite() { inter } else { 0.0 };
    let scaling = (slope.is_finite() && slope != 0.0 && !(slope == 1.0 && inter == 0.0))
        .then_some((slope, inter));

    // Spatial units: bits 0-2 of xyzt_units (0 unknown: taken as mm).
    let units = if layout.wide {
        f.i32(layout.xyzt_units) & 0x07
    } else {
        (head[layout.xyzt_units] & 0x07) as i32
    };
    let to_mm = match units {
        1 => 1000.0,
        3 => 1e-3,
        _ => 1.0,
    };
    let pixdim = [1, 2, 3].map(|i| real(layout.pixdim, i));
    let qform_code = code(layout.qform_code);
    let sform_code = code(layout.sform_code);
    let (affine, frame) = if sform_code > 0 {
        let mut m = [[0.0; 4]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = real(layout.srow, 4 * r + c);
            }
        }
        (
            Affine(m),
            Frame {
                space: "RAS".into(),
                source: "sform".into(),
                code: Some(xform_name(sform_code)),
            },
        )
    } else if qform_code > 0 {
        if pixdim.iter().any(|v| !(*v > 0.0)) {
            return Err(ImageError::BadTransform {
                message: format!("pixdim[1..=3] {pixdim:?} must be positive for the qform"),
            });
        }
        let bcd = [0, 1, 2].map(|i| real(layout.quatern, i));
        let offset = [3, 4, 5].map(|i| real(layout.quatern, i));
        let qfac = real(layout.pixdim, 0);
        if bcd.iter().chain(&offset).any(|v| !v.is_finite()) {
            return Err(ImageError::BadTransform {
                message: "the qform quaternion or offset is NaN or infinite".into(),
            });
        }
        (
            qform_affine(bcd, pixdim, qfac, offset),
            Frame {
                space: "RAS".into(),
                source: "qform".into(),
                code: Some(xform_name(qform_code)),
            },
        )
    } else {
        // Neither transform set (ANALYZE-style, NIfTI "method 1"): voxel sizes only.
        (
            Affine::diagonal(pixdim.map(f64::abs), [0.0; 3]),
            Frame {
                space: "unknown".into(),
                source: "pixdim".into(),
                code: None,
            },
        )
    };
    let affine = affine.scaled(to_mm);
    affine.validate()?;
    Ok((
        Header {
            kind,
            compressed: false,
            dims: dims.map(|d| d as usize),
            components: 1,
            scalar,
            big_endian: big,
            affine,
            frame,
            scaling,
        },
        vox_offset as u64,
    ))
}
