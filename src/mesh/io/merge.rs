//! Welding of exactly equal positions for STL, which stores every triangle's corners
//! separately: the vertex count becomes the number of distinct positions.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};

use crate::mesh::Point3;

/// A multiply-rotate hasher (the Fx scheme) with a final avalanche.
///
/// The keys are float bit patterns, not attacker-chosen strings that matter for DoS (a bad file
/// can at worst make its own parse slower), and SipHash would dominate the STL parse time.
/// Written here rather than adding a hashing crate for ten lines.
#[derive(Default, Clone, Copy)]
pub(super) struct BitHasher(u64);

const K: u64 = 0x517c_c1b7_2722_0a95;

impl Hasher for BitHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut a = [0u8; 8];
            a[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(a));
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(K);
    }
    fn write_u32(&mut self, x: u32) {
        self.write_u64(x as u64);
    }
    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }
    fn finish(&self) -> u64 {
        // hashbrown takes bucket bits from the low end and tag bits from the top: mix both.
        let h = self.0;
        (h ^ (h >> 32)).wrapping_mul(K) ^ (h >> 29)
    }
}

/// Bit pattern of a coordinate with -0.0 mapped to 0.0 (the same position).
fn key64(x: f64) -> u64 {
    if x == 0.0 { 0 } else { x.to_bits() }
}

fn key32(x: f32) -> u32 {
    if x == 0.0 { 0 } else { x.to_bits() }
}

/// A position key: the three f64 bit patterns (ASCII STL, parsed as f64).
#[derive(PartialEq, Eq, Clone, Copy)]
pub(super) struct Key64([u64; 3]);

impl Hash for Key64 {
    fn hash<H: Hasher>(&self, state: &mut H) {
        state.write_u64(self.0[0]);
        state.write_u64(self.0[1]);
        state.write_u64(self.0[2]);
    }
}

/// A position key from binary STL's f32 coordinates: half the bytes to hash and compare.
#[derive(PartialEq, Eq, Clone, Copy)]
pub(super) struct Key32([u32; 3]);

impl Hash for Key32 {
    fn hash<H: Hasher>(&self, state: &mut H) {
        state.write_u64(self.0[0] as u64 | (self.0[1] as u64) << 32);
        state.write_u32(self.0[2]);
    }
}

/// Collects distinct positions in first-seen order and hands out their indices.
pub(super) struct Welder<K> {
    map: HashMap<K, usize, BuildHasherDefault<BitHasher>>,
    pub(super) vertices: Vec<Point3>,
}

impl<K: Eq + Hash> Welder<K> {
    /// `expected_corners` sizes the tables (a closed triangle mesh has about corners / 6
    /// distinct positions); it is a hint only and is capped by the caller's limits.
    pub(super) fn with_capacity(expected_corners: usize) -> Self {
        let n = expected_corners / 5 + 16;
        Self {
            map: HashMap::with_capacity_and_hasher(n, Default::default()),
            vertices: Vec::with_capacity(n),
        }
    }

    fn insert(&mut self, key: K, p: Point3) -> usize {
        let next = self.vertices.len();
        let i = *self.map.entry(key).or_insert(next);
        if i == next {
            // -0.0 is stored as 0.0 so the stored position matches the key.
            self.vertices.push([p[0] + 0.0, p[1] + 0.0, p[2] + 0.0]);
        }
        i
    }

    pub(super) fn len(&self) -> usize {
        self.vertices.len()
    }
}

impl Welder<Key64> {
    /// The index of position `p`, adding it if new. `p` must be finite (callers check first).
    pub(super) fn index(&mut self, p: Point3) -> usize {
        self.insert(Key64([key64(p[0]), key64(p[1]), key64(p[2])]), p)
    }
}

impl Welder<Key32> {
    /// As `index`, for f32 input (exactly representable as f64, so the keys agree).
    pub(super) fn index_f32(&mut self, p: [f32; 3]) -> usize {
        let key = Key32([key32(p[0]), key32(p[1]), key32(p[2])]);
        self.insert(key, p.map(|c| c as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_positions_share_an_index_and_signed_zero_is_zero() {
        let mut w = Welder::<Key64>::with_capacity(9);
        assert_eq!(w.index([0.0, 1.0, 2.0]), 0);
        assert_eq!(w.index([1.0, 1.0, 2.0]), 1);
        assert_eq!(w.index([-0.0, 1.0, 2.0]), 0);
        assert_eq!(w.index([0.0, 1.0, 2.0 + f64::EPSILON * 2.0]), 2);
        assert_eq!(w.len(), 3);
        assert_eq!(w.vertices[0][0].to_bits(), 0);
        let mut w = Welder::<Key32>::with_capacity(9);
        assert_eq!(w.index_f32([0.5, -0.0, 1.0]), 0);
        assert_eq!(w.index_f32([0.5, 0.0, 1.0]), 0);
        assert_eq!(w.index_f32([0.5, 0.0, -1.0]), 1);
        assert_eq!(w.vertices[0][1].to_bits(), 0);
    }
}
