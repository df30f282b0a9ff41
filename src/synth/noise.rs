//! Vertex normals of a triangle list and Gaussian displacement along them, the "scanner noise"
//! of the synthetic cases and of `corrupt`.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::mesh::{Face, Point3, vec3};

/// Area-weighted unit vertex normals (zero for vertices no face uses).
pub fn vertex_normals(points: &[Point3], faces: &[Face]) -> Vec<Point3> {
    let mut normals = vec![[0.0; 3]; points.len()];
    for f in faces {
        // Twice the area vector: weighting by area comes for free.
        let n = vec3::triangle_normal(points[f[0]], points[f[1]], points[f[2]]);
        for &v in f {
            normals[v] = vec3::add(normals[v], n);
        }
    }
    for n in &mut normals {
        *n = vec3::normalize(*n);
    }
    normals
}

/// Moves each point by `N(0, sigma²)` mm along its normal, drawing in index order (so the result
/// depends on the seed only); returns the signed displacements, mm.
pub(crate) fn displace_along_normals(
    points: &mut [Point3],
    normals: &[Point3],
    sigma_mm: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    if sigma_mm == 0.0 {
        return vec![0.0; points.len()];
    }
    let normal = Normal::new(0.0, sigma_mm).expect("sigma is checked finite and positive");
    points
        .iter_mut()
        .zip(normals)
        .map(|(p, &n)| {
            let d: f64 = normal.sample(rng);
            *p = vec3::add(*p, vec3::scale(n, d));
            d
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn normals_of_a_tetrahedron_corner_point_outward() {
        let pts = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        // Outward winding of a closed tetrahedron.
        let faces = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let n = vertex_normals(&pts, &faces);
        let c = [0.25; 3];
        for (p, n) in pts.iter().zip(&n) {
            assert!((vec3::norm(*n) - 1.0).abs() < 1e-12);
            assert!(vec3::dot(*n, vec3::sub(*p, c)) > 0.0);
        }
    }

    #[test]
    fn displacement_has_the_asked_spread_and_is_seeded() {
        let n = 20_000;
        let normals = vec![[0.0, 0.0, 1.0]; n];
        let run = |seed| {
            let mut pts = vec![[0.0; 3]; n];
            let d = displace_along_normals(
                &mut pts,
                &normals,
                0.1,
                &mut ChaCha8Rng::seed_from_u64(seed),
            );
            (pts, d)
        };
        let (pts, d) = run(7);
        assert_eq!(run(7).0, pts);
        assert_ne!(run(8).0, pts);
        let mean = d.iter().sum::<f64>() / n as f64;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(
            mean.abs() < 0.005 && (sd - 0.1).abs() < 0.005,
            "{mean} {sd}"
        );
        assert!(pts.iter().zip(&d).all(|(p, &x)| p[2] == x && p[0] == 0.0));
    }
}
