//! The surface of a binary mask: manifold surface nets, the largest component kept.
//!
//! The boundary faces between inside and outside voxels (the "cuberille") are glued along
//! their edges, two by two; where four meet (two inside voxels touching only along an edge)
//! each inside voxel's two faces are glued together, so solids that touch along an edge stay
//! apart (6-connected inside). Around every lattice corner the faces then form one or more
//! closed fans, and each fan becomes its own vertex, so the result is a closed 2-manifold even
//! where voxels touch at a corner. Each vertex sits at the mean of its fan's face centres:
//! exactly the vertex naive surface nets puts on a binary field (the centroid of the edge
//! crossings), hence within the cell around its corner, within half a voxel of the boundary
//! per axis, and the quads are surface nets' quads. Quads are split along the shorter diagonal.
//!
//! Hand-written rather than `fast-surface-nets`: that crate is naive surface nets (one vertex
//! per cell, so non-manifold edges and vertices where voxels touch along an edge or at a
//! corner), samples a dense f32 field (1.6 GB for a 512 x 512 x 400 image) and gives f32
//! positions; here the work follows the boundary, and the input is the one-bit mask.

use super::mask::Mask;
use super::transform::Affine;
use crate::mesh::{Face, Mesh, Point3, vec3};

/// What extraction found and kept.
#[derive(Debug, Clone, PartialEq)]
pub struct Extraction {
    pub mesh: Mesh,
    /// Closed surfaces found (each solid's outer surface and each cavity).
    pub components: usize,
    /// Voxels enclosed by the kept surface (its solid, cavities filled).
    pub kept_voxels: u64,
    /// Outside voxels set to inside to keep the surface manifold (see `fill_pinches`).
    pub filled_voxels: u64,
}

/// One boundary face: the inside voxel it belongs to, the axis of its normal and its sign.
#[derive(Debug, Clone, Copy)]
struct BFace {
    voxel: [u32; 3],
    axis: u8,
    positive: bool,
}

impl BFace {
    /// Its four lattice corners (corner c of voxel v is at v + c - 1/2), counter-clockwise
    /// seen from outside (from the side the normal points to).
    fn corners(&self) -> [[u32; 3]; 4] {
        let a = self.axis as usize;
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let offs: [(u32, u32); 4] = if self.positive {
            [(0, 0), (1, 0), (1, 1), (0, 1)]
        } else {
            [(0, 0), (0, 1), (1, 1), (1, 0)]
        };
        offs.map(|(ob, oc)| {
            let mut p = self.voxel;
            if self.positive {
                p[a] += 1;
            }
            p[b] += ob;
            p[c] += oc;
            p
        })
    }

    /// The face centre in voxel-index coordinates.
    fn centre(&self) -> [f64; 3] {
        let mut p = self.voxel.map(|v| v as f64);
        p[self.axis as usize] += if self.positive { 0.5 } else { -0.5 };
        p
    }
}

struct UnionFind(Vec<u32>);

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind((0..n as u32).collect())
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let p = self.0[x as usize];
            self.0[x as usize] = self.0[p as usize];
            x = p;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            // Smaller root wins: deterministic, independent of call order's accidents.
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.0[hi as usize] = lo;
        }
    }
}

/// The glued cuberille of `mask`: faces, vertex class per face corner, face components, and
/// the lattice edges where four faces meet and both ends still share a vertex (pinches).
struct Glued {
    faces: Vec<BFace>,
    /// Union-find over face corners (`4 f + c`).
    corners: UnionFind,
    /// Union-find over faces.
    parts: UnionFind,
    /// For each pinch, an outside voxel beside it.
    pinches: Vec<[u32; 3]>,
}

fn boundary_faces(mask: &Mask) -> Vec<BFace> {
    let [nx, ny, _] = mask.dims;
    let mut faces = Vec::new();
    for idx in mask.iter_set() {
        let v = [idx % nx, (idx / nx) % ny, idx / (nx * ny)];
        let vi = v.map(|x| x as isize);
        for axis in 0..3u8 {
            for positive in [false, true] {
                let mut n = vi;
                n[axis as usize] += if positive { 1 } else { -1 };
                if !mask.get(n[0], n[1], n[2]) {
                    faces.push(BFace {
                        voxel: v.map(|x| x as u32),
                        axis,
                        positive,
                    });
                }
            }
        }
    }
    faces
}

fn glue(mask: &Mask) -> Glued {
    let faces = boundary_faces(mask);
    let [nx, ny, _] = mask.dims.map(|d| d as u64 + 1);
    let key = |p: [u32; 3]| p[0] as u64 + nx * (p[1] as u64 + ny * p[2] as u64);
    // Every face edge as (lower endpoint's key * 3 + edge axis, face, edge q: corners q, q+1).
    let mut edges: Vec<(u64, u32, u8)> = Vec::with_capacity(faces.len() * 4);
    for (f, face) in faces.iter().enumerate() {
        let c = face.corners();
        for q in 0..4 {
            let (p, r) = (c[q], c[(q + 1) % 4]);
            let axis = (0..3).find(|&a| p[a] != r[a]).unwrap_or(0);
            let lower = if key(p) < key(r) { p } else { r };
            edges.push((key(lower) * 3 + axis as u64, f as u32, q as u8));
        }
    }
    edges.sort_unstable();
    let mut corners = UnionFind::new(faces.len() * 4);
    let mut parts = UnionFind::new(faces.len());
    let mut pinches = Vec::new();
    // Glues face edge (f, q) to (g, r): the corners at the same lattice points become one.
    let join =
        |corners: &mut UnionFind, parts: &mut UnionFind, (f, q): (u32, u8), (g, _): (u32, u8)| {
            let cf = faces[f as usize].corners();
            let cg = faces[g as usize].corners();
            for a in [q as usize, (q as usize + 1) % 4] {
                let b = (0..4)
                    .find(|&b| cg[b] == cf[a])
                    .expect("glued faces share the edge");
                corners.union(4 * f + a as u32, 4 * g + b as u32);
            }
            parts.union(f, g);
        };
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j].0 == edges[i].0 {
            j += 1;
        }
        let group = &edges[i..j];
        match group.len() {
            2 => join(
                &mut corners,
                &mut parts,
                (group[0].1, group[0].2),
                (group[1].1, group[1].2),
            ),
            4 => {
                // Two inside voxels diagonal across the edge: glue each one's own two faces.
                let owner = |e: &(u64, u32, u8)| faces[e.1 as usize].voxel;
                let first = owner(&group[0]);
                let (mine, theirs): (Vec<&(u64, u32, u8)>, Vec<&(u64, u32, u8)>) =
                    group.iter().partition(|e| owner(e) == first);
                if mine.len() == 2 && theirs.len() == 2 {
                    join(
                        &mut corners,
                        &mut parts,
                        (mine[0].1, mine[0].2),
                        (mine[1].1, mine[1].2),
                    );
                    join(
                        &mut corners,
                        &mut parts,
                        (theirs[0].1, theirs[0].2),
                        (theirs[1].1, theirs[1].2),
                    );
                    // An outside voxel across the edge: the inside pair differs in both
                    // other axes; take the first's coordinate in one and the second's in the
                    // other.
                    let second = owner(theirs[0]);
                    let mut out = first;
                    let d = (0..3)
                        .filter(|&a| first[a] != second[a])
                        .nth(1)
                        .unwrap_or(0);
                    out[d] = second[d];
                    pinches.push((mine[0].1, mine[0].2, theirs[0].1, theirs[0].2, out));
                }
            }
            // An even count is guaranteed by construction (in and out alternate around an
            // edge); anything else would be a bug, and is left unglued.
            _ => {}
        }
        i = j;
    }
    // A pinch is harmful only when both its ends joined into one vertex anyway (the two
    // solids meet again around both corners): then one mesh edge would carry four faces.
    let mut harmful = Vec::new();
    for (f, q, g, r, out) in pinches {
        let ends = |corners: &mut UnionFind, f: u32, q: u8| {
            [q as u32, (q as u32 + 1) % 4].map(|a| {
                (
                    faces[f as usize].corners()[a as usize],
                    corners.find(4 * f + a),
                )
            })
        };
        let ef = ends(&mut corners, f, q);
        let eg = ends(&mut corners, g, r);
        let same = ef
            .iter()
            .all(|(p, cls)| eg.iter().any(|(p2, cls2)| p2 == p && cls2 == cls));
        if same {
            harmful.push(out);
        }
    }
    Glued {
        faces,
        corners,
        parts,
        pinches: harmful,
    }
}

/// Extracts the surface of `mask` in world coordinates (`affine`: index to mm), outward
/// oriented, keeping the component enclosing the most voxels. `None` when the mask is empty.
pub fn extract(mask: &Mask, affine: &Affine) -> Option<Extraction> {
    // Pinches whose ends both join would make non-manifold edges: fill an outside voxel beside
    // each and glue again (rare; a few rounds settle it).
    let mut filled_mask: Option<Mask> = None;
    let mut filled = 0u64;
    let mut glued = glue(mask);
    for _ in 0..16 {
        if glued.pinches.is_empty() {
            break;
        }
        let m = filled_mask.get_or_insert_with(|| mask.clone());
        for v in &glued.pinches {
            let [x, y, z] = v.map(|c| c as usize);
            if !m.get(x as isize, y as isize, z as isize) {
                m.set(x, y, z);
                filled += 1;
            }
        }
        glued = glue(m);
    }
    let Glued {
        faces,
        mut corners,
        mut parts,
        ..
    } = glued;
    if faces.is_empty() {
        return None;
    }

    // Components and the voxels each encloses (divergence theorem with F = (x, 0, 0)).
    let mut volume: std::collections::HashMap<u32, f64> = std::collections::HashMap::new();
    for (f, face) in faces.iter().enumerate() {
        let root = parts.find(f as u32);
        let e = volume.entry(root).or_insert(0.0);
        if face.axis == 0 {
            let x = face.centre()[0];
            *e += if face.positive { x } else { -x };
        }
    }
    let components = volume.len();
    let (&keep, &kept) = volume
        .iter()
        .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(a.0)))?;

    // One vertex per corner class of the kept faces, at the mean of its fan's face centres.
    let mut vertex_of: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
    let mut sums: Vec<([f64; 3], u32)> = Vec::new();
    let mut quads: Vec<[usize; 4]> = Vec::new();
    for (f, face) in faces.iter().enumerate() {
        if parts.find(f as u32) != keep {
            continue;
        }
        let centre = face.centre();
        let mut quad = [0usize; 4];
        for (c, slot) in quad.iter_mut().enumerate() {
            let class = corners.find(4 * f as u32 + c as u32);
            let v = *vertex_of.entry(class).or_insert_with(|| {
                sums.push(([0.0; 3], 0));
                sums.len() - 1
            });
            let s = &mut sums[v];
            for a in 0..3 {
                s.0[a] += centre[a];
            }
            s.1 += 1;
            *slot = v;
        }
        quads.push(quad);
    }
    let vertices: Vec<Point3> = sums
        .iter()
        .map(|(s, n)| affine.apply(s.map(|x| x / *n as f64)))
        .collect();
    let flip = affine.determinant() < 0.0;
    let mut tris: Vec<Face> = Vec::with_capacity(quads.len() * 2);
    for q in quads {
        let d02 = vec3::dist(vertices[q[0]], vertices[q[2]]);
        let d13 = vec3::dist(vertices[q[1]], vertices[q[3]]);
        let pair = if d02 <= d13 {
            [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
        } else {
            [[q[0], q[1], q[3]], [q[1], q[2], q[3]]]
        };
        for mut t in pair {
            if flip {
                t.swap(1, 2);
            }
            tris.push(t);
        }
    }
    let mesh = Mesh::new(vertices, tris).ok()?;
    Some(Extraction {
        mesh,
        components,
        kept_voxels: kept.round().max(0.0) as u64,
        filled_voxels: filled,
    })
}
