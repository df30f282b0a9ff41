//! The binary mask a label selects, one bit per voxel (a 512 x 512 x 400 image is 13 MB), with
//! its optional Gaussian smoothing.

use super::ImageError;

/// Voxels `i + nx (j + ny k)`, first axis fastest, as both formats store them.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub dims: [usize; 3],
    bits: Vec<u64>,
}

impl Mask {
    /// An empty mask; the caller has bounded `dims` (the voxel limit).
    pub fn new(dims: [usize; 3]) -> Mask {
        let n = dims[0] * dims[1] * dims[2];
        Mask {
            dims,
            bits: vec![0; n.div_ceil(64)],
        }
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn set_index(&mut self, idx: usize) {
        self.bits[idx >> 6] |= 1u64 << (idx & 63);
    }

    #[inline]
    pub fn get_index(&self, idx: usize) -> bool {
        (self.bits[idx >> 6] >> (idx & 63)) & 1 == 1
    }

    #[inline]
    pub fn set(&mut self, i: usize, j: usize, k: usize) {
        let idx = self.index(i, j, k);
        self.set_index(idx);
    }

    /// Whether voxel (i, j, k) is inside; outside the grid is outside.
    #[inline]
    pub fn get(&self, i: isize, j: isize, k: isize) -> bool {
        let [nx, ny, nz] = self.dims.map(|d| d as isize);
        if i < 0 || j < 0 || k < 0 || i >= nx || j >= ny || k >= nz {
            return false;
        }
        self.get_index(self.index(i as usize, j as usize, k as usize))
    }

    /// Voxels inside.
    pub fn count(&self) -> u64 {
        self.bits.iter().map(|w| w.count_ones() as u64).sum()
    }

    /// Indices of the inside voxels, in storage order.
    pub fn iter_set(&self) -> impl Iterator<Item = usize> + '_ {
        self.bits.iter().enumerate().flat_map(|(w, &word)| {
            let mut word = word;
            std::iter::from_fn(move || {
                if word == 0 {
                    return None;
                }
                let b = word.trailing_zeros() as usize;
                word &= word - 1;
                Some(w * 64 + b)
            })
        })
    }

    /// The inclusive index box of the inside voxels; `None` when empty.
    pub fn bounds(&self) -> Option<([usize; 3], [usize; 3])> {
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        let (nx, ny) = (self.dims[0], self.dims[1]);
        let mut any = false;
        for idx in self.iter_set() {
            let p = [idx % nx, (idx / nx) % ny, idx / (nx * ny)];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            any = true;
        }
        any.then_some((lo, hi))
    }
}

/// Largest smoothing width accepted, in voxels of the finest axis (wider blurs the aorta away).
pub const MAX_SMOOTH_VOXELS: f64 = 8.0;

/// The mask blurred by a Gaussian of standard deviation `sigma_mm` (per axis `sigma_mm /
/// spacing`), thresholded at one half: small specks and one-voxel notches go, the shape stays.
/// Works on the mask's bounding box plus three sigmas, so its cost follows the structure, not
/// the image.
pub fn smooth(mask: &Mask, spacing: [f64; 3], sigma_mm: f64) -> Result<Mask, ImageError> {
    if sigma_mm == 0.0 {
        return Ok(mask.clone());
    }
    let finest = spacing.iter().copied().fold(f64::INFINITY, f64::min);
    if !(sigma_mm > 0.0 && sigma_mm <= MAX_SMOOTH_VOXELS * finest) {
        return Err(ImageError::BadOption(format!(
            "smooth {sigma_mm} mm is not in 0..={} mm ({MAX_SMOOTH_VOXELS} voxels)",
            MAX_SMOOTH_VOXELS * finest
        )));
    }
    let Some((lo, hi)) = mask.bounds() else {
        return Ok(mask.clone());
    };
    let sigma = [0, 1, 2].map(|a| sigma_mm / spacing[a]);
    let radius = sigma.map(|s| (3.0 * s).ceil() as usize);
    let start = [0, 1, 2].map(|a| lo[a].saturating_sub(radius[a]));
    let end = [0, 1, 2].map(|a| (hi[a] + radius[a] + 1).min(mask.dims[a]));
    let n = [0, 1, 2].map(|a| end[a] - start[a]);
    let mut field = vec![0f32; n[0] * n[1] * n[2]];
    let at = |i: usize, j: usize, k: usize| i + n[0] * (j + n[1] * k);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let g = mask.get(
                    (start[0] + i) as isize,
                    (start[1] + j) as isize,
                    (start[2] + k) as isize,
                );
                if g {
                    field[at(i, j, k)] = 1.0;
                }
            }
        }
    }
    let strides = [1, n[0], n[0] * n[1]];
    let mut line = Vec::new();
    for axis in 0..3 {
        let kernel: Vec<f32> = {
            let r = radius[axis] as isize;
            let w: Vec<f64> = (-r..=r)
                .map(|x| (-0.5 * (x as f64 / sigma[axis]).powi(2)).exp())
                .collect();
            let sum: f64 = w.iter().sum();
            w.iter().map(|v| (v / sum) as f32).collect()
        };
        let r = radius[axis] as isize;
        let len = n[axis];
        let stride = strides[axis];
        // Every line along `axis`: its first element's offset.
        let others: Vec<usize> = (0..3).filter(|&a| a != axis).collect();
        for b in 0..n[others[1]] {
            for a in 0..n[others[0]] {
                let base = a * strides[others[0]] + b * strides[others[1]];
                line.clear();
                line.extend((0..len).map(|t| field[base + t * stride]));
                for t in 0..len {
                    let mut acc = 0f32;
                    for (q, w) in kernel.iter().enumerate() {
                        let s = t as isize + q as isize - r;
                        if s >= 0 && (s as usize) < len {
                            acc += w * line[s as usize];
                        }
                    }
                    field[base + t * stride] = acc;
                }
            }
        }
    }
    let mut out = Mask::new(mask.dims);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                if field[at(i, j, k)] > 0.5 {
                    out.set(start[0] + i, start[1] + j, start[2] + k);
                }
            }
        }
    }
    Ok(out)
}
