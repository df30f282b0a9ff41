//! The voxel-to-world transform: a 3 x 4 affine from voxel indices (i, j, k; voxel centres at
//! integers) to world millimetres, where it came from, and the world frame it names.

use super::ImageError;

/// `world = m[.][0..3] . (i, j, k) + m[.][3]`, rows x, y, z; mm.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Affine(pub [[f64; 4]; 3]);

impl Affine {
    /// Axis-aligned: `spacing` mm per index step, `origin` at voxel (0, 0, 0).
    pub fn diagonal(spacing: [f64; 3], origin: [f64; 3]) -> Affine {
        let mut m = [[0.0; 4]; 3];
        for r in 0..3 {
            m[r][r] = spacing[r];
            m[r][3] = origin[r];
        }
        Affine(m)
    }

    /// From three direction columns (world step per index step) and the origin.
    pub fn from_columns(columns: [[f64; 3]; 3], origin: [f64; 3]) -> Affine {
        let mut m = [[0.0; 4]; 3];
        for (c, col) in columns.iter().enumerate() {
            for r in 0..3 {
                m[r][c] = col[r];
            }
        }
        for r in 0..3 {
            m[r][3] = origin[r];
        }
        Affine(m)
    }

    /// The world point of (fractional) voxel index `p`.
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.0;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3],
        ]
    }

    /// Determinant of the 3 x 3 part (negative: the index axes are left-handed in the world).
    pub fn determinant(&self) -> f64 {
        let m = &self.0;
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }

    /// Length of each index axis in the world: the voxel spacing, mm.
    pub fn spacing(&self) -> [f64; 3] {
        let m = &self.0;
        [0, 1, 2].map(|c| (m[0][c].powi(2) + m[1][c].powi(2) + m[2][c].powi(2)).sqrt())
    }

    /// Every entry scaled by `s` (a length-unit conversion).
    pub fn scaled(&self, s: f64) -> Affine {
        Affine(self.0.map(|row| row.map(|v| v * s)))
    }

    /// Refuses NaN or infinite entries, a zero-length axis and (near) parallel axes: the
    /// transform must be invertible for the surface to be a surface.
    pub fn validate(&self) -> Result<(), ImageError> {
        if self.0.iter().flatten().any(|v| !v.is_finite()) {
            return Err(ImageError::BadTransform {
                message: "it has NaN or infinite entries".into(),
            });
        }
        let s = self.spacing();
        if s.iter().any(|&v| v <= 0.0) {
            return Err(ImageError::BadTransform {
                message: format!("an axis has zero length (spacing {s:?})"),
            });
        }
        // |det| relative to the product of the axis lengths is the volume of the unit cell
        // the directions span: 1 for orthogonal axes, 0 for dependent ones.
        let shear = self.determinant().abs() / (s[0] * s[1] * s[2]);
        if !(shear > 1e-6) {
            return Err(ImageError::BadTransform {
                message: "its axes are (nearly) linearly dependent: not invertible".into(),
            });
        }
        Ok(())
    }
}

/// The world frame the coordinates are in, and which header field gave the transform.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    /// `RAS` (NIfTI's world: +x right, +y anterior, +z superior), `LPS` (DICOM, ITK, NRRD from 3D Slicer), another NRRD space name as
    /// written, or `unknown` when the file names none (index axes scaled by the spacing).
    pub space: String,
    /// `sform`, `qform`, `pixdim` (NIfTI), `space directions` or `spacings` (NRRD).
    pub source: String,
    /// NIfTI's xform code of the transform used (`scanner_anat`, `aligned_anat`, `talairach`,
    /// `mni_152`, `template_other`); absent for NRRD.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub code: Option<String>,
}

/// A NIfTI qform: unit quaternion (b, c, d; a = sqrt(1 - b^2 - c^2 - d^2)), voxel sizes and
/// `qfac` (the sign of the third axis), offsets. As in the NIfTI-1 header's comment (method 2).
pub fn qform_affine(bcd: [f64; 3], pixdim: [f64; 3], qfac: f64, offset: [f64; 3]) -> Affine {
    let [mut b, mut c, mut d] = bcd;
    let sq = 1.0 - (b * b + c * c + d * d);
    let a = if sq < 1e-7 {
        // Rounding made the quaternion slightly longer than one: a 180-degree rotation.
        let n = (b * b + c * c + d * d).sqrt();
        if n > 0.0 {
            b /= n;
            c /= n;
            d /= n;
        }
        0.0
    } else {
        sq.sqrt()
    };
    let r = [
        [
            a * a + b * b - c * c - d * d,
            2.0 * (b * c - a * d),
            2.0 * (b * d + a * c),
        ],
        [
            2.0 * (b * c + a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d - a * b),
        ],
        [
            2.0 * (b * d - a * c),
            2.0 * (c * d + a * b),
            a * a + d * d - c * c - b * b,
        ],
    ];
    let qfac = if qfac < 0.0 { -1.0 } else { 1.0 };
    let scale = [pixdim[0], pixdim[1], pixdim[2] * qfac];
    let mut m = [[0.0; 4]; 3];
    for row in 0..3 {
        for col in 0..3 {
            m[row][col] = r[row][col] * scale[col];
        }
        m[row][3] = offset[row];
    }
    Affine(m)
}
