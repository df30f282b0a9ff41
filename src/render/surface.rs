//! Shaded views of a triangle surface as scene polygons (orthographic, Lambert shading, the
//! painter's algorithm: triangles sorted back to front), and the mode picture built from them:
//! a model's mode k at -sd, 0 and +sd from two fixed views, coloured by the mode's displacement.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use super::RenderError;
use super::scene::{Anchor, Item, Rgb, Scene};
use crate::mesh::{Face, Point3};
use crate::ssm::model::ShapeModel;

/// A camera: screen right, screen up and the direction towards the viewer, orthonormal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub name: &'static str,
    pub right: Vector3<f64>,
    pub up: Vector3<f64>,
    pub toward: Vector3<f64>,
}

/// Where a set of shapes is drawn: a common centre and half-extent (mm), so that shapes drawn in
/// one frame compare in size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub center: Vector3<f64>,
    pub half_extent: f64,
}

/// The two fixed views of a tube: its longest principal axis up the picture, looking along the
/// smallest ("front") and along the middle axis ("side"). Axis signs are fixed so the same
/// shape always gives the same picture.
pub fn principal_views(points: &[Point3]) -> Vec<View> {
    let n = points.len().max(1) as f64;
    let c = points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + Vector3::from(*p))
        / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = Vector3::from(*p) - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let axis = |i: usize| {
        let v: Vector3<f64> = eig.eigenvectors.column(order[i]).into_owned();
        // The largest component positive: a deterministic sign.
        let k = v.iamax();
        if v[k] < 0.0 { -v } else { v }
    };
    let (long, mid, small) = (axis(0), axis(1), axis(2));
    let front = View {
        name: "front",
        right: mid,
        up: long,
        toward: mid.cross(&long),
    };
    let side_toward = mid;
    let side_right = long.cross(&side_toward);
    let side = View {
        name: "side",
        right: side_right,
        up: long,
        toward: side_toward,
    };
    debug_assert!(front.toward.dot(&small).abs() > 0.99);
    vec![front, side]
}

/// The frame holding every point of `shapes` as seen from every view in `views`.
pub fn frame_of(shapes: &[&[Point3]], views: &[View]) -> Frame {
    let all = shapes.iter().flat_map(|s| s.iter());
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for p in all {
        let v = Vector3::from(*p);
        lo = lo.inf(&v);
        hi = hi.sup(&v);
    }
    let center = (lo + hi) / 2.0;
    let mut half: f64 = 1e-9;
    for s in shapes {
        for p in s.iter() {
            let d = Vector3::from(*p) - center;
            for v in views {
                half = half.max(d.dot(&v.right).abs()).max(d.dot(&v.up).abs());
            }
        }
    }
    Frame {
        center,
        half_extent: half,
    }
}

/// A sequential colour map (dark blue through green to yellow), t in 0..1.
pub fn colormap(t: f64) -> Rgb {
    const STOPS: [(f64, [f64; 3]); 5] = [
        (0.0, [68.0, 1.0, 84.0]),
        (0.25, [59.0, 82.0, 139.0]),
        (0.5, [33.0, 145.0, 140.0]),
        (0.75, [94.0, 201.0, 98.0]),
        (1.0, [253.0, 231.0, 37.0]),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let i = STOPS.iter().rposition(|(s, _)| *s <= t).unwrap_or(0).min(3);
    let (t0, c0) = STOPS[i];
    let (t1, c1) = STOPS[i + 1];
    let f = (t - t0) / (t1 - t0);
    let mix = |k: usize| (c0[k] + (c1[k] - c0[k]) * f).round() as u8;
    Rgb(mix(0), mix(1), mix(2))
}

/// Draws `vertices`/`faces` seen from `view` into the pixel box `[x, y, w, h]` of `scene`;
/// each vertex coloured by `values[i] / max_value` through `colormap`, or light grey.
#[allow(clippy::too_many_arguments)]
pub fn draw_surface(
    scene: &mut Scene,
    rect: [f64; 4],
    vertices: &[Point3],
    faces: &[Face],
    values: Option<(&[f64], f64)>,
    view: &View,
    frame: &Frame,
) {
    let [x, y, w, h] = rect;
    let scale = 0.95 * (w.min(h) / 2.0) / frame.half_extent;
    let (cx, cy) = (x + w / 2.0, y + h / 2.0);
    let project = |p: &Point3| {
        let d = Vector3::from(*p) - frame.center;
        (
            [
                cx + scale * d.dot(&view.right),
                cy - scale * d.dot(&view.up),
            ],
            d.dot(&view.toward),
        )
    };
    let projected: Vec<([f64; 2], f64)> = vertices.iter().map(project).collect();
    let mut order: Vec<(f64, usize)> = faces
        .iter()
        .enumerate()
        .filter(|(_, f)| f.iter().all(|&i| i < vertices.len()))
        .map(|(k, f)| (f.iter().map(|&i| projected[i].1).sum::<f64>() / 3.0, k))
        .collect();
    // Back to front: the nearest triangle is painted last.
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let light = (view.toward * 0.8 + view.up * 0.45 + view.right * 0.35).normalize();
    for (_, k) in order {
        let [a, b, c] = faces[k];
        let (pa, pb, pc) = (
            Vector3::from(vertices[a]),
            Vector3::from(vertices[b]),
            Vector3::from(vertices[c]),
        );
        let n = (pb - pa).cross(&(pc - pa));
        let len = n.norm();
        if len <= 0.0 || !len.is_finite() {
            continue;
        }
        // Two-sided: the inside of an open tube is lit like its outside.
        let lambert = (n / len).dot(&light).abs();
        let base = match values {
            Some((v, max)) if max > 0.0 => colormap((v[a] + v[b] + v[c]) / 3.0 / max),
            _ => Rgb(205, 200, 190),
        };
        let fill = base.scaled(0.3 + 0.7 * lambert);
        scene.push(Item::Polygon {
            points: vec![projected[a].0, projected[b].0, projected[c].0],
            fill,
            stroke: Some((fill, 0.6)),
        });
    }
}

/// Mode `k` of `model` at -sd, 0 and +sd (columns) from the front and the side (rows), coloured
/// by the displacement |sd sqrt(lambda_k) phi_k| in mm, with a colour bar.
pub fn mode_picture(
    model: &ShapeModel,
    k: usize,
    sd: f64,
    width: u32,
    height: u32,
) -> Result<Scene, RenderError> {
    let minus = model
        .mode(k, -sd)
        .map_err(|e| RenderError::Empty(e.to_string()))?;
    let plus = model
        .mode(k, sd)
        .map_err(|e| RenderError::Empty(e.to_string()))?;
    let s = sd.abs() * model.eigenvalues[k].max(0.0).sqrt();
    let magnitude: Vec<f64> = model.modes[k]
        .iter()
        .map(|m| s * (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt())
        .collect();
    let max = magnitude.iter().copied().fold(0.0, f64::max);
    let views = principal_views(&model.mean);
    let frame = frame_of(&[&minus, &model.mean, &plus], &views);

    let (w, h) = (f64::from(width), f64::from(height));
    let mut scene = Scene::new(width, height);
    let (header, footer) = (56.0, 56.0);
    let cell_w = w / 3.0;
    let cell_h = (h - header - footer) / views.len() as f64;
    scene.text(
        w / 2.0,
        22.0,
        format!(
            "mode {} ({:.1} % of variance)",
            k + 1,
            100.0 * model.explained_variance()[k]
        ),
        16.0,
        Anchor::Middle,
    );
    let columns: [(String, &[Point3], bool); 3] = [
        (format!("{:+} sd", -sd), &minus, true),
        ("mean".into(), &model.mean, false),
        (format!("{:+} sd", sd), &plus, true),
    ];
    for (c, (label, pts, coloured)) in columns.iter().enumerate() {
        scene.text(
            cell_w * (c as f64 + 0.5),
            header - 10.0,
            label.clone(),
            13.0,
            Anchor::Middle,
        );
        for (r, view) in views.iter().enumerate() {
            let values = coloured.then_some((magnitude.as_slice(), max));
            draw_surface(
                &mut scene,
                [
                    c as f64 * cell_w,
                    header + r as f64 * cell_h,
                    cell_w,
                    cell_h,
                ],
                pts,
                &model.faces,
                values,
                view,
                &frame,
            );
        }
    }
    for (r, view) in views.iter().enumerate() {
        scene.push(Item::Text {
            x: 14.0,
            y: header + (r as f64 + 0.5) * cell_h,
            text: view.name.into(),
            size: 12.0,
            anchor: Anchor::Middle,
            color: Rgb::GREY,
            vertical: true,
        });
    }
    colour_bar(
        &mut scene,
        [w * 0.25, h - footer + 14.0, w * 0.5, 12.0],
        max,
    );
    Ok(scene)
}

/// A horizontal colour bar for 0..max mm with its end labels.
fn colour_bar(scene: &mut Scene, rect: [f64; 4], max: f64) {
    let [x, y, w, h] = rect;
    let steps = 64;
    for i in 0..steps {
        scene.push(Item::Rect {
            x: x + w * i as f64 / steps as f64,
            y,
            w: w / steps as f64 + 0.5,
            h,
            fill: colormap((i as f64 + 0.5) / steps as f64),
        });
    }
    scene.text(x - 6.0, y + h - 1.0, "0 mm", 11.0, Anchor::End);
    scene.text(
        x + w + 6.0,
        y + h - 1.0,
        format!("{max:.2} mm"),
        11.0,
        Anchor::Start,
    );
    scene.text(
        x + w / 2.0,
        y + h + 16.0,
        "displacement",
        11.0,
        Anchor::Middle,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::model::grid_faces;

    fn tube(nu: usize, nv: usize, radius: f64) -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..nu {
            let t = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
            for j in 0..nv {
                pts.push([
                    radius * t.cos(),
                    radius * t.sin(),
                    60.0 * j as f64 / (nv - 1) as f64,
                ]);
            }
        }
        pts
    }

    #[test]
    fn a_tube_stands_upright_and_fills_its_box() {
        let pts = tube(17, 9, 10.0);
        let views = principal_views(&pts);
        assert!(
            views[0].up.z.abs() > 0.999,
            "long axis up: {:?}",
            views[0].up
        );
        let frame = frame_of(&[&pts], &views);
        assert!((frame.half_extent - 30.0).abs() < 1e-6);
        let mut scene = Scene::new(200, 200);
        draw_surface(
            &mut scene,
            [0.0, 0.0, 200.0, 200.0],
            &pts,
            &grid_faces(17, 9),
            None,
            &views[0],
            &frame,
        );
        let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
        for item in &scene.items {
            if let Item::Polygon { points, .. } = item {
                for p in points {
                    ymin = ymin.min(p[1]);
                    ymax = ymax.max(p[1]);
                }
            }
        }
        assert!(
            ymin > 0.0 && ymin < 10.0 && ymax < 200.0 && ymax > 190.0,
            "{ymin} {ymax}"
        );
    }

    #[test]
    fn colormap_runs_dark_to_light() {
        let lum = |c: Rgb| u32::from(c.0) + u32::from(c.1) + u32::from(c.2);
        assert!(lum(colormap(0.0)) < lum(colormap(0.5)));
        assert!(lum(colormap(0.5)) < lum(colormap(1.0)));
        assert_eq!(colormap(f64::NAN), colormap(0.0));
    }
}
