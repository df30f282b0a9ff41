//! The end-to-end term: where a model's end rings belong on a scan that holds both of its ends.
//!
//! A trained model's end rings are where preprocessing trimmed its training meshes (SPEC 1.2
//! stage 3: planes at fractions of the centerline, moved past ragged ends and caps). The same
//! trimming applied to the scan (`FitOptions::end_trim`, the model's training trim: caps opened
//! and holes filled first, as preprocessing does) says where the model's ends lie on it. Every
//! landmark of the model's two end rings is then paired with its projection on the matching
//! plane, so the fit is pulled along the tube until its ends sit there, from either side.
//! Without it the pairs never see the scan beyond the model's end rings (those pairs are
//! rejected, rightly, while the model is shorter), and a fit slid along the tube stays half
//! covered.
//!
//! A scan whose ends do not match the model's (a radius far from the end ring's, ends much
//! closer together than the model's, a trim that fails) gets no end pairs: a partial scan is
//! fitted by its surface alone and its uncovered part reported by `coverage.rs`.

use super::pairs::{Pair, Surface};
use super::split::ScanStages;
use crate::mesh::align::{Similarity, principal_axes};
use crate::mesh::centerline::{EndSource, find_ends};
use crate::mesh::trim::{self, TrimOptions};
use crate::mesh::vec3::{add, dist, dot, normalize, scale, sub};
use crate::mesh::{Mesh, Point3, Topology};

/// Whether a fit pulls its end rings onto the scan's ends (`FitOptions::end_to_end`). In JSON
/// `"auto"`, `"on"` or `"off"`; `true` and `false` are read as on and off (the option's form
/// before `auto`), and on and off are written that way, so older clients read them; `null` is
/// auto.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EndToEnd {
    /// On when the scan holds both of the model's ends: two end loops once its flat caps are
    /// opened (an open tube, or a capped one whose caps are found) with its holes filled between
    /// them; off otherwise. Each iteration still checks that the ends match the model's.
    #[default]
    Auto,
    /// Always try (a scan whose ends do not match the model's still gets no end pairs).
    On,
    Off,
}

impl EndToEnd {
    /// Its name in JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            EndToEnd::Auto => "auto",
            EndToEnd::On => "on",
            EndToEnd::Off => "off",
        }
    }
}

impl serde::Serialize for EndToEnd {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            EndToEnd::Auto => s.serialize_str("auto"),
            EndToEnd::On => s.serialize_bool(true),
            EndToEnd::Off => s.serialize_bool(false),
        }
    }
}

impl<'de> serde::Deserialize<'de> for EndToEnd {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Form {
            Switch(bool),
            Name(String),
        }
        // `null` is the default, as for the options the API documents as nullable.
        match Option::<Form>::deserialize(d)? {
            None => Ok(EndToEnd::Auto),
            Some(Form::Switch(true)) => Ok(EndToEnd::On),
            Some(Form::Switch(false)) => Ok(EndToEnd::Off),
            Some(Form::Name(n)) => match n.as_str() {
                "auto" => Ok(EndToEnd::Auto),
                "on" => Ok(EndToEnd::On),
                "off" => Ok(EndToEnd::Off),
                _ => Err(serde::de::Error::custom(format!(
                    "end_to_end must be \"auto\", \"on\", \"off\", true or false, not {n:?}"
                ))),
            },
        }
    }
}

/// Share of the data term the end pairs carry together.
pub(super) const END_WEIGHT: f64 = 0.3;

/// One end of the scan where the model's end belongs: a point on the trimming plane (the cut
/// loop's centroid), the plane's unit normal pointing out of the tube, and the loop's mean
/// radius (mm), all in the scan's frame.
#[derive(Debug, Clone)]
pub(super) struct ScanEnd {
    pub point: Point3,
    pub normal: Point3,
    pub radius: f64,
}

/// The scan's two ends, bottom first: where the model's training trim cut the scan
/// (`stages.trimmed`), or with `trim_options` `None` the scan's two end loops themselves (after
/// its flat caps are opened); `None` when the scan is not a tube with two such ends.
pub(super) fn scan_ends(
    stages: &ScanStages,
    trim_options: Option<&TrimOptions>,
) -> Option<[ScanEnd; 2]> {
    let base = &stages.base;
    if trim_options.is_none() {
        let topo = Topology::build(base);
        let ends = find_ends(base, &topo, None).ok()?;
        if ends.source != EndSource::Loops {
            return None;
        }
        return Some([loop_end(base, &ends.bottom)?, loop_end(base, &ends.top)?]);
    }
    let (cut, report) = stages.trimmed.as_ref()?;
    let loops = Topology::build(cut).boundary_loops();
    let p = cut.vertices();
    let end = |plane: &trim::Plane| -> Option<ScanEnd> {
        let n = normalize(plane.normal);
        // The cut's loop on this plane: the boundary loop lying closest to it.
        let off = |l: &Vec<usize>| {
            l.iter()
                .map(|&v| dot(sub(p[v], plane.point), n).abs())
                .fold(0.0, f64::max)
                + 1e-3 * dist(centroid(p, l), plane.point)
        };
        let l = loops
            .iter()
            .filter(|l| l.len() >= 3)
            .min_by(|a, b| off(a).total_cmp(&off(b)))?;
        let c = centroid(p, l);
        let radius = l.iter().map(|&v| dist(p[v], c)).sum::<f64>() / l.len() as f64;
        (radius > 0.0 && radius.is_finite()).then(|| ScanEnd {
            // The plane's point nearest the loop's centroid.
            point: sub(c, scale(n, dot(sub(c, plane.point), n))),
            normal: scale(n, -1.0),
            radius,
        })
    };
    Some([end(&report.planes[0])?, end(&report.planes[1])?])
}

/// An end loop as an end: its centroid, the normal of its best-fit plane turned away from the
/// tube's nearby wall, its mean radius.
fn loop_end(mesh: &Mesh, l: &[usize]) -> Option<ScanEnd> {
    let p = mesh.vertices();
    if l.len() < 3 {
        return None;
    }
    let points: Vec<Point3> = l.iter().map(|&v| p[v]).collect();
    let (c, axes, _) = principal_axes(&points);
    let radius = points.iter().map(|q| dist(*q, c)).sum::<f64>() / points.len() as f64;
    let mut n = normalize([axes[(0, 2)], axes[(1, 2)], axes[(2, 2)]]);
    // The wall within two radii of the loop lies on the tube's side of it.
    let on_loop: std::collections::HashSet<usize> = l.iter().copied().collect();
    let near: Vec<Point3> = (0..p.len())
        .filter(|v| !on_loop.contains(v) && dist(p[*v], c) <= 2.0 * radius)
        .map(|v| p[v])
        .collect();
    if near.is_empty() || !(radius > 0.0 && radius.is_finite()) {
        return None;
    }
    if dot(n, sub(c, mean(&near))) < 0.0 {
        n = scale(n, -1.0);
    }
    Some(ScanEnd {
        point: c,
        normal: n,
        radius,
    })
}

fn centroid(p: &[Point3], vs: &[usize]) -> Point3 {
    mean(&vs.iter().map(|&v| p[v]).collect::<Vec<_>>())
}

fn mean(points: &[Point3]) -> Point3 {
    scale(
        points.iter().fold([0.0; 3], |a, &p| add(a, p)),
        1.0 / points.len().max(1) as f64,
    )
}

/// The end pairs for the current surface and pose (`t`: scan -> model), each pair's weight
/// its share of `END_WEIGHT`; empty when the scan's ends are not the model's: a scan end's
/// radius (model frame) outside 0.5..2 times its ring's, the scan's ends much closer together
/// than the model's, or a plane turned more than 60 degrees from its ring's axis.
pub(super) fn end_pairs(
    ends: &[ScanEnd; 2],
    surface: &Surface,
    t: &Similarity,
    nu: usize,
) -> Vec<Pair> {
    let nv = surface.nv;
    let ring = |j: usize| -> Vec<usize> { (0..nu).map(|i| i * nv + j).collect() };
    let rings = [ring(0), ring(nv - 1)];
    let inner = [ring(1), ring(nv - 2)];
    let centre = |r: &[usize]| mean(&r.iter().map(|&k| surface.points[k]).collect::<Vec<_>>());
    let ring_c = [centre(&rings[0]), centre(&rings[1])];
    let ring_r: Vec<f64> = (0..2)
        .map(|e| {
            rings[e]
                .iter()
                .map(|&k| dist(surface.points[k], ring_c[e]))
                .sum::<f64>()
                / nu as f64
        })
        .collect();
    let scan_c = [t.apply(ends[0].point), t.apply(ends[1].point)];
    // Which scan end is the proximal one: the assignment with the nearer centroids.
    let straight = dist(scan_c[0], ring_c[0]) + dist(scan_c[1], ring_c[1]);
    let crossed = dist(scan_c[1], ring_c[0]) + dist(scan_c[0], ring_c[1]);
    let order = if straight <= crossed { [0, 1] } else { [1, 0] };
    let model_span = dist(ring_c[0], ring_c[1]);
    if dist(scan_c[0], scan_c[1]) < 0.5 * model_span {
        return Vec::new();
    }
    let origin = t.apply([0.0; 3]);
    let rot = |v: Point3| normalize(sub(t.apply(v), origin));
    let mut planes = Vec::with_capacity(2);
    for e in 0..2 {
        let end = &ends[order[e]];
        let r = end.radius * t.scale;
        if !(r > 0.5 * ring_r[e] && r < 2.0 * ring_r[e]) {
            return Vec::new();
        }
        let axis = normalize(sub(ring_c[e], centre(&inner[e])));
        let n = rot(end.normal);
        if dot(n, axis) < 0.5 {
            return Vec::new();
        }
        planes.push((t.apply(end.point), n));
    }
    let inv = t.inverse();
    let mut out = Vec::with_capacity(2 * nu);
    for e in 0..2 {
        let (q, n) = planes[e];
        for &k in &rings[e] {
            let x = surface.points[k];
            // The landmark's projection on the plane: both the point-to-plane and the
            // point-to-point rows then measure the distance along the plane's normal.
            let target = sub(x, scale(n, dot(sub(x, q), n)));
            out.push(Pair {
                scan: inv.apply(target),
                verts: [k; 3],
                bary: [1.0, 0.0, 0.0],
                normal: n,
                weight: 0.0,
            });
        }
    }
    let w = END_WEIGHT / out.len().max(1) as f64;
    out.iter_mut().for_each(|p| p.weight = w);
    out
}
