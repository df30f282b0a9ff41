//! Edge and vertex adjacency of a triangle mesh: the structure the report, repair and every
//! preprocessing stage walk (edges with their faces, one-rings, boundary loops, components).

use super::{Face, Mesh};

/// An undirected edge `v[0] < v[1]` and the faces that use it (1 = boundary, 2 = interior,
/// more = non-manifold).
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub v: [usize; 2],
    pub faces: Vec<usize>,
}

/// Adjacency built once from a mesh; indices refer to that mesh's vertices and faces.
///
/// Degenerate faces that repeat a vertex contribute only their distinct edges.
#[derive(Debug, Clone)]
pub struct Topology {
    n_vertices: usize,
    faces: Vec<Face>,
    edges: Vec<Edge>,
    /// CSR: faces around each vertex.
    vf_start: Vec<usize>,
    vf: Vec<usize>,
    /// CSR: edges (indices into `edges`) around each vertex.
    ve_start: Vec<usize>,
    ve: Vec<usize>,
}

impl Topology {
    pub fn build(mesh: &Mesh) -> Self {
        Self::from_faces(mesh.n_vertices(), mesh.faces())
    }

    /// Same as `build`, for a face list whose indices are all below `n_vertices`.
    pub fn from_faces(n_vertices: usize, faces: &[Face]) -> Self {
        // Sort-based edge construction: (lo, hi, face) triples grouped by (lo, hi).
        let mut triples: Vec<(usize, usize, usize)> = Vec::with_capacity(faces.len() * 3);
        for (fi, f) in faces.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                if a != b {
                    triples.push((a.min(b), a.max(b), fi));
                }
            }
        }
        triples.sort_unstable();
        let mut edges: Vec<Edge> = Vec::with_capacity(triples.len() / 2 + 1);
        for (lo, hi, fi) in triples {
            match edges.last_mut() {
                Some(e) if e.v == [lo, hi] => {
                    if e.faces.last() != Some(&fi) {
                        e.faces.push(fi);
                    }
                }
                _ => edges.push(Edge {
                    v: [lo, hi],
                    faces: vec![fi],
                }),
            }
        }
        let (vf_start, vf) = csr(
            n_vertices,
            faces.iter().enumerate().flat_map(|(fi, f)| {
                let distinct = [f[0], f[1], f[2]];
                (0..3)
                    .filter(move |&k| !distinct[..k].contains(&distinct[k]))
                    .map(move |k| (distinct[k], fi))
            }),
        );
        let (ve_start, ve) = csr(
            n_vertices,
            edges
                .iter()
                .enumerate()
                .flat_map(|(ei, e)| [(e.v[0], ei), (e.v[1], ei)]),
        );
        Self {
            n_vertices,
            faces: faces.to_vec(),
            edges,
            vf_start,
            vf,
            ve_start,
            ve,
        }
    }

    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }

    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// Faces incident to vertex `v`.
    pub fn vertex_faces(&self, v: usize) -> &[usize] {
        &self.vf[self.vf_start[v]..self.vf_start[v + 1]]
    }

    /// Edges (indices into `edges()`) incident to vertex `v`.
    pub fn vertex_edges(&self, v: usize) -> &[usize] {
        &self.ve[self.ve_start[v]..self.ve_start[v + 1]]
    }

    /// The one-ring: vertices sharing an edge with `v`, in edge order (not angular order).
    pub fn neighbors(&self, v: usize) -> impl Iterator<Item = usize> + '_ {
        self.vertex_edges(v).iter().map(move |&e| {
            let [a, b] = self.edges[e].v;
            if a == v { b } else { a }
        })
    }

    /// Index of the edge between `a` and `b`, if there is one.
    pub fn find_edge(&self, a: usize, b: usize) -> Option<usize> {
        let key = [a.min(b), a.max(b)];
        self.vertex_edges(a)
            .iter()
            .copied()
            .find(|&e| self.edges[e].v == key)
    }

    pub fn is_boundary_edge(&self, e: usize) -> bool {
        self.edges[e].faces.len() == 1
    }

    /// A vertex on at least one boundary edge.
    pub fn is_boundary_vertex(&self, v: usize) -> bool {
        self.vertex_edges(v)
            .iter()
            .any(|&e| self.is_boundary_edge(e))
    }

    /// Edges used by more than two faces.
    pub fn non_manifold_edges(&self) -> Vec<usize> {
        (0..self.edges.len())
            .filter(|&e| self.edges[e].faces.len() > 2)
            .collect()
    }

    /// Vertices whose incident faces do not form a single fan (bow-tie vertices), or that lie on a
    /// non-manifold edge. Isolated vertices (no faces) are not counted.
    pub fn non_manifold_vertices(&self) -> Vec<usize> {
        let mut out = Vec::new();
        for v in 0..self.n_vertices {
            let vfaces = self.vertex_faces(v);
            if vfaces.is_empty() {
                continue;
            }
            if self
                .vertex_edges(v)
                .iter()
                .any(|&e| self.edges[e].faces.len() > 2)
            {
                out.push(v);
                continue;
            }
            // Flood the faces around v through edges incident to v; one fan means one group.
            let mut seen = vec![false; vfaces.len()];
            let mut stack = vec![0usize];
            seen[0] = true;
            let mut reached = 1;
            while let Some(i) = stack.pop() {
                let f = self.faces[vfaces[i]];
                for &w in f.iter().filter(|&&w| w != v) {
                    if let Some(e) = self.find_edge(v, w) {
                        for &g in &self.edges[e].faces {
                            if let Some(j) = vfaces.iter().position(|&x| x == g) {
                                if !seen[j] {
                                    seen[j] = true;
                                    reached += 1;
                                    stack.push(j);
                                }
                            }
                        }
                    }
                }
            }
            if reached != vfaces.len() {
                out.push(v);
            }
        }
        out
    }

    /// Connected components over faces (faces sharing an edge): a label per face and the count.
    pub fn face_components(&self) -> (Vec<usize>, usize) {
        let n = self.faces.len();
        let mut label = vec![usize::MAX; n];
        let mut count = 0;
        let mut stack = Vec::new();
        for seed in 0..n {
            if label[seed] != usize::MAX {
                continue;
            }
            label[seed] = count;
            stack.push(seed);
            while let Some(f) = stack.pop() {
                let face = self.faces[f];
                for k in 0..3 {
                    let (a, b) = (face[k], face[(k + 1) % 3]);
                    if a == b {
                        continue;
                    }
                    if let Some(e) = self.find_edge(a, b) {
                        for &g in &self.edges[e].faces {
                            if label[g] == usize::MAX {
                                label[g] = count;
                                stack.push(g);
                            }
                        }
                    }
                }
            }
            count += 1;
        }
        (label, count)
    }

    /// Boundary loops as ordered vertex cycles, each following the faces' winding (the face lies
    /// to the left of `loop[i] -> loop[i+1]`). The first vertex is not repeated at the end.
    ///
    /// Where a vertex carries several boundary loops (a pinch), each outgoing boundary half-edge is
    /// used once, so every boundary edge belongs to exactly one loop.
    pub fn boundary_loops(&self) -> Vec<Vec<usize>> {
        // Directed boundary half-edges a -> b, taken from the one face of each boundary edge.
        let mut next: Vec<Vec<(usize, usize)>> = vec![Vec::new(); self.n_vertices];
        let mut n_half = 0;
        for (ei, e) in self.edges.iter().enumerate() {
            if e.faces.len() != 1 {
                continue;
            }
            let f = self.faces[e.faces[0]];
            let (a, b) = (0..3)
                .map(|k| (f[k], f[(k + 1) % 3]))
                .find(|&(a, b)| [a.min(b), a.max(b)] == e.v)
                .expect("a boundary edge is an edge of its face");
            next[a].push((b, ei));
            n_half += 1;
        }
        let mut used = vec![false; self.edges.len()];
        let mut loops = Vec::new();
        let mut done = 0;
        for start in 0..self.n_vertices {
            while let Some(&(_, first_edge)) = next[start].iter().find(|&&(_, ei)| !used[ei]) {
                let mut cycle = vec![start];
                let mut cur_edge = first_edge;
                let mut cur = start;
                loop {
                    used[cur_edge] = true;
                    done += 1;
                    let (b, _) = *next[cur].iter().find(|&&(_, ei)| ei == cur_edge).unwrap();
                    cur = b;
                    if cur == start {
                        break;
                    }
                    cycle.push(cur);
                    match next[cur].iter().find(|&&(_, ei)| !used[ei]) {
                        Some(&(_, ei)) => cur_edge = ei,
                        None => break, // inconsistent winding: an open chain, reported as is
                    }
                }
                loops.push(cycle);
            }
            if done == n_half {
                break;
            }
        }
        loops
    }
}

/// Builds a compressed-sparse-row adjacency from (row, value) pairs.
fn csr(
    n_rows: usize,
    pairs: impl Iterator<Item = (usize, usize)> + Clone,
) -> (Vec<usize>, Vec<usize>) {
    let mut start = vec![0usize; n_rows + 1];
    for (r, _) in pairs.clone() {
        start[r + 1] += 1;
    }
    for i in 0..n_rows {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut values = vec![0usize; start[n_rows]];
    for (r, v) in pairs {
        values[fill[r]] = v;
        fill[r] += 1;
    }
    (start, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An open square of two triangles.
    fn square() -> Mesh {
        Mesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn square_has_one_boundary_loop_following_the_winding() {
        let t = Topology::build(&square());
        assert_eq!(t.edges().len(), 5);
        let loops = t.boundary_loops();
        assert_eq!(loops.len(), 1);
        let l = &loops[0];
        assert_eq!(l.len(), 4);
        let i = l.iter().position(|&v| v == 0).unwrap();
        assert_eq!(
            l[(i + 1) % 4],
            1,
            "counter-clockwise faces give a counter-clockwise loop"
        );
        assert_eq!(t.face_components().1, 1);
        assert!(t.non_manifold_edges().is_empty());
        assert!(t.non_manifold_vertices().is_empty());
    }

    #[test]
    fn bow_tie_vertex_is_non_manifold() {
        let m = Mesh::new(
            vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [-1.0, -1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 3, 4]],
        )
        .unwrap();
        let t = Topology::build(&m);
        assert_eq!(t.non_manifold_vertices(), vec![0]);
        assert_eq!(t.face_components().1, 2);
        assert_eq!(t.boundary_loops().len(), 2);
    }

    #[test]
    fn fin_edge_is_non_manifold() {
        let m = Mesh::new(
            vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
        )
        .unwrap();
        let t = Topology::build(&m);
        assert_eq!(t.non_manifold_edges().len(), 1);
        assert!(t.non_manifold_vertices().contains(&0));
    }
}
