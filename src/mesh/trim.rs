//! Trimming (SPEC 1.2 stage 3, paper 3.1.2): cut the tube by two planes perpendicular to its
//! centerline (at fractions of its length, past the ragged ends) or by explicit planes, exactly
//! (triangles split on the plane), so every shape ends at corresponding places with clean
//! single-loop ends. Caps and ragged ends are removed by the cut.

use super::centerline::{self, Centerline, CenterlineError, EndSource};
use super::topology::face_components_of;
use super::vec3::{add, dot, normalize, scale, sub};
use super::{Face, Mesh, Point3};
use std::collections::HashMap;

/// A cutting plane: the kept side is the one `normal` points to.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plane {
    /// mm.
    pub point: Point3,
    pub normal: Point3,
}

impl Plane {
    fn signed(&self, p: Point3) -> f64 {
        dot(sub(p, self.point), self.normal)
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TrimOptions {
    /// Where the planes sit, as fractions of the centerline length from the bottom end.
    pub fractions: [f64; 2],
    /// Explicit planes (bottom, top) instead of the fractions; normals are turned to face the
    /// tube's middle, so either direction may be given.
    pub planes: Option<[Plane; 2]>,
    /// Points near the bottom and top ends, when the automatic rule would pick other ends.
    pub ends: Option<[Point3; 2]>,
    /// A plane is moved at least this far (mm) past the ragged end it replaces.
    pub margin_mm: f64,
    /// Cross-sections sampled for the centerline.
    pub sections: usize,
    /// A tube is at least this many times as long as its typical diameter (the median over the
    /// cross-sections); anything stubbier (a closed sphere, a blob) is refused.
    pub min_aspect: f64,
}

impl Default for TrimOptions {
    fn default() -> Self {
        Self {
            fractions: [0.05, 0.95],
            planes: None,
            ends: None,
            margin_mm: 1.0,
            sections: 64,
            min_aspect: 2.0,
        }
    }
}

/// What trimming did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrimReport {
    /// The planes used (bottom, top), normals facing the kept part.
    pub planes: [Plane; 2],
    /// How the ends were found: `loops`, `loop_and_extremity`, `extremities`, `client`.
    pub end_source: EndSource,
    pub centerline_length_mm: f64,
    /// Centerline length between the two planes.
    pub kept_length_mm: f64,
    pub bottom_loop_vertices: usize,
    pub top_loop_vertices: usize,
    pub vertices: usize,
    pub faces: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrimError {
    #[error(transparent)]
    Centerline(#[from] CenterlineError),
    #[error("the fractions must satisfy 0 <= bottom < top <= 1 (got {0} and {1})")]
    BadFractions(f64, f64),
    #[error(
        "the ends are too ragged for the fractions: the bottom plane at {bottom:.1} mm would lie past the top plane at {top:.1} mm; lower the fractions' margins or name the planes"
    )]
    Overlap { bottom: f64, top: f64 },
    #[error(
        "after the cut the {which} end is {loops} boundary loops, not one: the plane crosses a hole or a branch; move it with `fractions` or `planes`"
    )]
    EndNotClean { which: &'static str, loops: usize },
    #[error("nothing is left between the two planes")]
    Empty,
    #[error(
        "the surface is not a tube: its centerline is {length_mm:.1} mm long but its typical \
         diameter is {diameter_mm:.1} mm (a tube is at least {min_aspect} times as long)"
    )]
    NotATube {
        length_mm: f64,
        diameter_mm: f64,
        min_aspect: f64,
    },
}

/// Trims the tube; returns the trimmed mesh, the report and the centerline of the input.
pub fn trim(
    mesh: &Mesh,
    options: &TrimOptions,
) -> Result<(Mesh, TrimReport, Centerline), TrimError> {
    let [f0, f1] = options.fractions;
    if !(0.0..=1.0).contains(&f0) || !(0.0..=1.0).contains(&f1) || f0 >= f1 {
        return Err(TrimError::BadFractions(f0, f1));
    }
    let topo = mesh.topology();
    let ends = centerline::find_ends(mesh, topo, options.ends)?;
    let cl = centerline::centerline(mesh, topo, &ends, options.sections)?;
    let length = cl.length();
    let mut radii = cl.radii.clone();
    radii.sort_by(f64::total_cmp);
    let diameter = 2.0 * radii[radii.len() / 2];
    if length < options.min_aspect * diameter {
        return Err(TrimError::NotATube {
            length_mm: length,
            diameter_mm: diameter,
            min_aspect: options.min_aspect,
        });
    }
    // Arc-length coordinate of every vertex, through its harmonic value.
    let s: Vec<f64> = cl
        .field
        .iter()
        .map(|&phi| cl.arc_length_at_level(phi))
        .collect();

    let (bottom, top) = match options.planes {
        Some([b, t]) => {
            let mid = cl.at(0.5 * length).0;
            let face_mid = |p: Plane| {
                let n = normalize(p.normal);
                if dot(sub(mid, p.point), n) < 0.0 {
                    Plane {
                        point: p.point,
                        normal: scale(n, -1.0),
                    }
                } else {
                    Plane {
                        point: p.point,
                        normal: n,
                    }
                }
            };
            (face_mid(b), face_mid(t))
        }
        None => {
            // Past the ragged ends: the planes at the fractions, moved inwards until every
            // vertex of the end they replace lies at least the margin beyond them.
            let sb = past_end(
                &cl,
                mesh.vertices(),
                &ends.bottom,
                f0 * length,
                1.0,
                options,
            );
            let st = past_end(&cl, mesh.vertices(), &ends.top, f1 * length, -1.0, options);
            if sb >= st {
                return Err(TrimError::Overlap {
                    bottom: sb,
                    top: st,
                });
            }
            (plane_at(&cl, sb, 1.0), plane_at(&cl, st, -1.0))
        }
    };

    // Each plane acts only near its own end: a plane through the ascending aorta, extended,
    // would also cross the descending aorta of an arch. The window is the plane's arc-length
    // position plus a few local radii, enough for a plane tilted against the level sets.
    let window = |p: &Plane| {
        let sp = nearest_arc_length(&cl, p.point);
        let r = cl.at(sp).2;
        (sp, 3.0 * r + options.margin_mm)
    };
    let (sb, wb) = window(&bottom);
    let (st, wt) = window(&top);

    let (bottom_cut, s_bottom) = cut(mesh, &s, &bottom, Near::Below(sb + wb))?;
    let (current, _) = cut(&bottom_cut, &s_bottom, &top, Near::Above(st - wt))?;
    drop(bottom_cut);
    let loops = current.topology().boundary_loops();
    let on = |p: &Plane, l: &Vec<usize>| {
        let tol = 1e-6 * (1.0 + crate::mesh::vec3::norm(p.point));
        l.iter()
            .all(|&v| p.signed(current.vertices()[v]).abs() <= tol)
    };
    let bottom_loops: Vec<&Vec<usize>> = loops.iter().filter(|l| on(&bottom, l)).collect();
    let top_loops: Vec<&Vec<usize>> = loops.iter().filter(|l| on(&top, l)).collect();
    if bottom_loops.len() != 1 {
        return Err(TrimError::EndNotClean {
            which: "bottom",
            loops: bottom_loops.len(),
        });
    }
    if top_loops.len() != 1 {
        return Err(TrimError::EndNotClean {
            which: "top",
            loops: top_loops.len(),
        });
    }
    let report = TrimReport {
        planes: [bottom, top],
        end_source: ends.source,
        centerline_length_mm: length,
        kept_length_mm: (st - sb).max(0.0),
        bottom_loop_vertices: bottom_loops[0].len(),
        top_loop_vertices: top_loops[0].len(),
        vertices: current.n_vertices(),
        faces: current.n_faces(),
    };
    Ok((current, report, cl))
}

/// The plane perpendicular to the centerline at arc length `s_at`, its normal along the
/// centerline's direction times `inward` (+1 at the bottom end, -1 at the top), facing the kept
/// middle.
fn plane_at(cl: &Centerline, s_at: f64, inward: f64) -> Plane {
    let (point, tangent, _) = cl.at(s_at);
    Plane {
        point,
        normal: scale(tangent, inward),
    }
}

/// Arc length of the plane that replaces one end: `s_start` (the fraction's position) moved
/// inwards until every vertex of `end` near the plane's cross-section lies at least `margin_mm`
/// on the cut-off side of the plane perpendicular to the centerline there.
///
/// The end's own vertices all carry the field's end value, so their arc length says nothing
/// about how far a ragged (oblique, wavy) end reaches: the centerline starts at the first level
/// set past the end, which runs through the middle of the raggedness. The reach is measured in
/// space instead, as each vertex's signed distance to the plane. A plane that still crossed the
/// end loop would leave an end that is part plane, part old border: no clean loop.
fn past_end(
    cl: &Centerline,
    p: &[Point3],
    end: &[usize],
    s_start: f64,
    inward: f64,
    options: &TrimOptions,
) -> f64 {
    let length = cl.length();
    let mut s_at = s_start;
    // The tangent turns with the plane's position, so the deficit is re-measured after each
    // move; on a tube the moves shrink at once (a few steps), the bound only stops a pathology.
    for _ in 0..32 {
        let plane = plane_at(cl, s_at, inward);
        // Only the end vertices around this cross-section count: a plane far from its end
        // (fractions inside an arch) is never crossed by it, though the end may lie on the kept
        // side of the plane's far extension (the cut keeps the largest piece there). A vertex
        // that crosses the cross-section lies within about a radius of its centre.
        let near = 2.0 * cl.at(s_at).2 + options.margin_mm;
        let reach = end
            .iter()
            .filter(|&&v| super::vec3::dist(p[v], plane.point) <= near)
            .map(|&v| plane.signed(p[v]))
            .fold(f64::NEG_INFINITY, f64::max);
        let deficit = reach + options.margin_mm;
        if deficit <= 1e-9 {
            break;
        }
        // Moving the plane by d along the centerline moves it about d along its own normal.
        let next = (s_at + inward * deficit.max(1e-3)).clamp(0.0, length);
        if next == s_at {
            break;
        }
        s_at = next;
    }
    s_at
}

/// Arc length of the centerline point nearest to `p`.
fn nearest_arc_length(cl: &Centerline, p: Point3) -> f64 {
    let k = (0..cl.points.len())
        .min_by(|&a, &b| {
            crate::mesh::vec3::dist(cl.points[a], p)
                .total_cmp(&crate::mesh::vec3::dist(cl.points[b], p))
        })
        .unwrap_or(0);
    cl.arc_length[k]
}

/// Which vertices a plane may cut: those whose arc length is below / above a bound.
#[derive(Debug, Clone, Copy)]
enum Near {
    Below(f64),
    Above(f64),
}

impl Near {
    fn contains(self, s: f64) -> bool {
        match self {
            Near::Below(b) => s <= b,
            Near::Above(a) => s >= a,
        }
    }
}

/// Cuts `mesh` by `plane` where its vertices are `near` the plane's end, keeps the positive side
/// and then the largest remaining component; `s` (arc length per vertex) is carried along.
fn cut(mesh: &Mesh, s: &[f64], plane: &Plane, near: Near) -> Result<(Mesh, Vec<f64>), TrimError> {
    let mut vertices = mesh.vertices().to_vec();
    let mut s = s.to_vec();
    let mean_edge = mean_edge_length(mesh);
    // Signed distances, with vertices within a fraction of an edge snapped onto the plane so the
    // cut never leaves slivers; vertices far from this end count as kept.
    let snap = 0.15 * mean_edge;
    let mut d: Vec<f64> = Vec::with_capacity(vertices.len());
    for (v, p) in vertices.iter_mut().enumerate() {
        if !near.contains(s[v]) {
            d.push(f64::INFINITY);
            continue;
        }
        let dv = plane.signed(*p);
        if dv.abs() < snap {
            *p = sub(*p, scale(plane.normal, dv));
            d.push(0.0);
        } else {
            d.push(dv);
        }
    }
    let mut split: HashMap<(usize, usize), usize> = HashMap::new();
    let mut faces: Vec<Face> = Vec::with_capacity(mesh.n_faces());
    for f in mesh.faces() {
        let side = f.map(|v| d[v]);
        if side.iter().all(|&x| x >= 0.0) {
            faces.push(*f);
            continue;
        }
        if side.iter().all(|&x| x <= 0.0) {
            continue;
        }
        // The triangle's positive part: a convex polygon of kept corners and edge crossings.
        let mut poly: Vec<usize> = Vec::with_capacity(4);
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if d[a] >= 0.0 {
                poly.push(a);
            }
            if (d[a] > 0.0 && d[b] < 0.0) || (d[a] < 0.0 && d[b] > 0.0) {
                let key = (a.min(b), a.max(b));
                let idx = *split.entry(key).or_insert_with(|| {
                    let t = d[a] / (d[a] - d[b]);
                    let p = add(vertices[a], scale(sub(vertices[b], vertices[a]), t));
                    // Exactly on the plane, whatever rounding did.
                    let p = sub(p, scale(plane.normal, plane.signed(p)));
                    vertices.push(p);
                    s.push(s[a] + t * (s[b] - s[a]));
                    vertices.len() - 1
                });
                poly.push(idx);
            }
        }
        for k in 1..poly.len().saturating_sub(1) {
            let tri = [poly[0], poly[k], poly[k + 1]];
            if tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2] {
                faces.push(tri);
            }
        }
    }
    if faces.is_empty() {
        return Err(TrimError::Empty);
    }
    // Keep the largest component (by face count): what the plane severed is gone.
    let (label, count) = face_components_of(vertices.len(), &faces);
    let mut sizes = vec![0usize; count];
    for &l in &label {
        sizes[l] += 1;
    }
    let keep = (0..count)
        .max_by_key(|&c| (sizes[c], std::cmp::Reverse(c)))
        .unwrap_or(0);
    let faces: Vec<Face> = faces
        .iter()
        .zip(&label)
        .filter(|(_, l)| **l == keep)
        .map(|(f, _)| *f)
        .collect();
    // Compact: drop unreferenced vertices.
    let mut map = vec![usize::MAX; vertices.len()];
    let mut out_v = Vec::new();
    let mut out_s = Vec::new();
    let faces: Vec<Face> = faces
        .iter()
        .map(|f| {
            f.map(|v| {
                if map[v] == usize::MAX {
                    map[v] = out_v.len();
                    out_v.push(vertices[v]);
                    out_s.push(s[v]);
                }
                map[v]
            })
        })
        .collect();
    let m = Mesh::new(out_v, faces).map_err(|_| TrimError::Empty)?;
    Ok((m, out_s))
}

/// Mean length of the faces' edges (each interior edge counted twice), mm.
pub(crate) fn mean_edge_length(mesh: &Mesh) -> f64 {
    let p = mesh.vertices();
    let total: f64 = mesh
        .faces()
        .iter()
        .map(|f| {
            (0..3)
                .map(|k| crate::mesh::vec3::dist(p[f[k]], p[f[(k + 1) % 3]]))
                .sum::<f64>()
        })
        .sum();
    total / (3 * mesh.n_faces()).max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Topology;

    /// A straight open tube along z with wavy (ragged) ends of amplitude `wave` mm.
    fn ragged_tube(radius: f64, length: f64, wave: f64, n_t: usize, n_z: usize) -> Mesh {
        let mut v = Vec::new();
        for j in 0..n_z {
            for i in 0..n_t {
                let th = std::f64::consts::TAU * i as f64 / n_t as f64;
                let mut z = length * j as f64 / (n_z - 1) as f64;
                if j == 0 {
                    z += wave * (1.0 + (3.0 * th).sin());
                }
                if j == n_z - 1 {
                    z -= wave * (1.0 + (2.0 * th).cos());
                }
                v.push([radius * th.cos(), radius * th.sin(), z]);
            }
        }
        let mut f = Vec::new();
        for j in 0..n_z - 1 {
            for i in 0..n_t {
                let (a, b) = (j * n_t + i, j * n_t + (i + 1) % n_t);
                f.push([a, b, b + n_t]);
                f.push([a, b + n_t, a + n_t]);
            }
        }
        Mesh::new(v, f).unwrap()
    }

    #[test]
    fn ragged_ends_are_cut_to_planar_single_loops() {
        let m = ragged_tube(12.0, 80.0, 2.0, 64, 81);
        let (t, report, _) = trim(&m, &TrimOptions::default()).unwrap();
        assert_eq!(Topology::build(&t).boundary_loops().len(), 2);
        for p in report.planes {
            assert!(
                p.normal[2].abs() > 0.999,
                "planes are perpendicular to the axis: {p:?}"
            );
        }
        let zb = report.planes[0].point[2];
        let zt = report.planes[1].point[2];
        assert!(
            zb > 4.0 + 1.0 - 1e-6 && zt < 76.0,
            "planes at z {zb} and {zt} clear the ragged ends"
        );
        let (zmin, zmax) = t
            .vertices()
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[2]), b.max(p[2])));
        assert!(
            (zmin - zb).abs() < 0.05 && (zmax - zt).abs() < 0.05,
            "kept z {zmin}..{zmax}, planes {report:?}"
        );
        for p in t.vertices() {
            assert!(report.planes.iter().all(|pl| pl.signed(*p) >= -1e-9));
        }
        // Every kept vertex is still on the cylinder.
        for p in t.vertices() {
            assert!(((p[0] * p[0] + p[1] * p[1]).sqrt() - 12.0).abs() < 0.1);
        }
        assert!(crate::mesh::report::measure(&t).non_manifold_edges == 0);
    }

    /// r3: an oblique end (the cut drops `tilt` mm on one side, rises on the other) reaches
    /// farther into the tube than the 5 % fraction from the centerline's end, which starts in
    /// the middle of the obliquity; the plane must still clear the whole end loop.
    #[test]
    fn r3_plane_clears_an_oblique_end_loop() {
        let (radius, length, tilt, n_t, n_z) = (14.0, 80.0, 5.0, 64, 81);
        let mut m = ragged_tube(radius, length, 0.0, n_t, n_z);
        let (mut v, f) = m.clone().into_parts();
        let top_ring = (n_z - 1) * n_t..n_z * n_t;
        for (i, p) in v[top_ring.clone()].iter_mut().enumerate() {
            let th = std::f64::consts::TAU * i as f64 / n_t as f64;
            // Rings below shrink with the top one, so the wall stays a valid strip.
            p[2] -= tilt * (1.0 + th.cos());
        }
        for j in (n_z - 12)..(n_z - 1) {
            let w = (j - (n_z - 12)) as f64 / 11.0;
            for i in 0..n_t {
                let th = std::f64::consts::TAU * i as f64 / n_t as f64;
                v[j * n_t + i][2] -= w * tilt * (1.0 + th.cos());
            }
        }
        m = Mesh::new(v, f).unwrap();
        let opts = TrimOptions::default();
        let (t, report, _) = trim(&m, &opts).unwrap();
        assert_eq!(Topology::build(&t).boundary_loops().len(), 2);
        let top = report.planes[1];
        let reach = top_ring
            .map(|v| top.signed(m.vertices()[v]))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            reach <= -opts.margin_mm + 1e-6,
            "the top end loop reaches {reach} mm past the plane"
        );
        // Not farther in than needed: the loop's lowest point is 2 * tilt below the top.
        let z_low = length - 2.0 * tilt;
        assert!(
            top.point[2] > z_low - opts.margin_mm - 1.0,
            "top plane at z {} (end loop from z {z_low})",
            top.point[2]
        );
    }

    #[test]
    fn explicit_planes_are_used_whatever_their_normal_direction() {
        let m = ragged_tube(10.0, 60.0, 0.0, 48, 61);
        let planes = [
            Plane {
                point: [0.0, 0.0, 10.0],
                normal: [0.0, 0.0, -1.0],
            },
            Plane {
                point: [0.0, 0.0, 50.0],
                normal: [0.0, 0.1, 1.0],
            },
        ];
        let opts = TrimOptions {
            planes: Some(planes),
            ..TrimOptions::default()
        };
        let (t, report, _) = trim(&m, &opts).unwrap();
        assert!(report.planes[0].normal[2] > 0.0 && report.planes[1].normal[2] < 0.0);
        for p in t.vertices() {
            assert!(report.planes.iter().all(|pl| pl.signed(*p) >= -1e-9));
        }
        assert!(report.bottom_loop_vertices >= 48);
    }

    #[test]
    fn bad_fractions_are_refused() {
        let m = ragged_tube(10.0, 60.0, 0.0, 24, 20);
        let opts = TrimOptions {
            fractions: [0.6, 0.4],
            ..TrimOptions::default()
        };
        assert!(matches!(trim(&m, &opts), Err(TrimError::BadFractions(..))));
    }
}
