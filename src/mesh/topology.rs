//! Edge and vertex adjacency of a triangle mesh: the structure the report, repair and every
//! preprocessing stage walk (edges with their faces, one-rings, boundary loops, components).

use super::{Face, Mesh};

/// An undirected edge `v[0] < v[1]` and the faces that use it (1 = boundary, 2 = interior,
/// more = non-manifold).
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub v: [usize; 2],
    pub faces: EdgeFaces,
}

/// The faces of one edge, read as a slice. Up to two are stored inline, so building the
/// topology of a manifold mesh allocates nothing per edge (a `Vec` per edge was a third of the
/// build time on 70,000 faces).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EdgeFaces {
    inline: [usize; 2],
    len: usize,
    /// All faces, once there are more than two (a non-manifold edge).
    spill: Vec<usize>,
}

impl EdgeFaces {
    pub fn push(&mut self, face: usize) {
        if self.len < 2 {
            self.inline[self.len] = face;
        } else {
            if self.len == 2 {
                self.spill.extend_from_slice(&self.inline);
            }
            self.spill.push(face);
        }
        self.len += 1;
    }
}

impl std::ops::Deref for EdgeFaces {
    type Target = [usize];
    fn deref(&self) -> &[usize] {
        if self.len > 2 {
            &self.spill
        } else {
            &self.inline[..self.len]
        }
    }
}

impl<'a> IntoIterator for &'a EdgeFaces {
    type Item = &'a usize;
    type IntoIter = std::slice::Iter<'a, usize>;
    fn into_iter(self) -> Self::IntoIter {
        self[..].iter()
    }
}

/// Marks a face side without an edge (its two vertices are one index).
const NO_EDGE: usize = usize::MAX;

/// Adjacency built once from a mesh; indices refer to that mesh's vertices and faces.
///
/// Degenerate faces that repeat a vertex contribute only their distinct edges.
#[derive(Debug, Clone)]
pub struct Topology {
    n_vertices: usize,
    faces: Vec<Face>,
    edges: Vec<Edge>,
    /// Per face, the edge of each side (`NO_EDGE` where the side repeats a vertex).
    face_edges: Vec<[usize; 3]>,
    /// CSR: faces around each vertex.
    vf_start: Vec<usize>,
    vf: Vec<usize>,
    /// CSR: edges (indices into `edges`) around each vertex.
    ve_start: Vec<usize>,
    ve: Vec<usize>,
    /// [`Topology::face_components`], computed on first use and kept: the raw mesh's topology
    /// is asked by the pipeline's check, by repair and, handed on, by hole filling.
    components: std::sync::OnceLock<(Vec<usize>, usize)>,
}

/// Indices of the faces touching a vertex within `rings` edges of `seeds` (`n_vertices` bounds
/// every index): the faces whose local topology gives those vertices their whole one-rings, so
/// a patch operation need not build the topology of the whole mesh.
pub fn faces_near(n_vertices: usize, faces: &[Face], seeds: &[usize], rings: usize) -> Vec<usize> {
    let mut mark = vec![false; n_vertices];
    for &s in seeds {
        mark[s] = true;
    }
    let mut near: Vec<usize> = Vec::new();
    for round in 0..=rings {
        near.clear();
        near.extend((0..faces.len()).filter(|&f| faces[f].iter().any(|&v| mark[v])));
        if round < rings {
            for &f in &near {
                for &v in &faces[f] {
                    mark[v] = true;
                }
            }
        }
    }
    near
}

/// Every face side (two distinct vertices) bucketed by its smaller vertex, a counting sort:
/// `bucket[start[v]..start[v + 1]]` holds the sides whose smaller vertex is `v`, each packed as
/// (larger vertex << 32) | (3 * face + side), in face order. Sorting a bucket brings each
/// edge's sides together, by face then side. Needs fewer than 2^32 vertices and face sides.
fn packed_sides(n_vertices: usize, faces: &[Face]) -> (Vec<u32>, Vec<u64>) {
    let mut start = vec![0u32; n_vertices + 1];
    for f in faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a != b {
                start[a.min(b) + 1] += 1;
            }
        }
    }
    for i in 0..n_vertices {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut bucket = vec![0u64; start[n_vertices] as usize];
    for (fi, f) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a != b {
                let lo = a.min(b);
                bucket[fill[lo] as usize] = ((a.max(b) as u64) << 32) | (3 * fi + k) as u64;
                fill[lo] += 1;
            }
        }
    }
    drop(fill);
    (start, bucket)
}

/// Connected components over faces sharing an edge, labelled as
/// [`Topology::face_components`] labels them (in the order of each component's first face), for
/// a face list whose indices are all below `n_vertices`, without the rest of the topology: a
/// stage that only keeps or drops pieces (trimming's cuts) needs no edge list, vertex lists or
/// face sides, which are most of a build's time and memory.
pub fn face_components_of(n_vertices: usize, faces: &[Face]) -> (Vec<usize>, usize) {
    if n_vertices >= u32::MAX as usize || 3 * faces.len() >= u32::MAX as usize {
        return Topology::from_faces(n_vertices, faces).face_components();
    }
    let (start, mut bucket) = packed_sides(n_vertices, faces);
    // Union-find over the faces, joined along every edge.
    let mut parent: Vec<u32> = (0..faces.len() as u32).collect();
    fn root(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    let face = |side: u64| (side & 0xffff_ffff) as u32 / 3;
    for lo in 0..n_vertices {
        let sides = &mut bucket[start[lo] as usize..start[lo + 1] as usize];
        sides.sort_unstable();
        for w in sides.windows(2) {
            if w[0] >> 32 == w[1] >> 32 {
                let (a, b) = (root(&mut parent, face(w[0])), root(&mut parent, face(w[1])));
                if a != b {
                    parent[a.max(b) as usize] = a.min(b);
                }
            }
        }
    }
    // Labels in the order of each component's first face.
    let mut label_of_root = vec![usize::MAX; faces.len()];
    let mut label = Vec::with_capacity(faces.len());
    let mut count = 0;
    for f in 0..faces.len() as u32 {
        let r = root(&mut parent, f) as usize;
        if label_of_root[r] == usize::MAX {
            label_of_root[r] = count;
            count += 1;
        }
        label.push(label_of_root[r]);
    }
    (label, count)
}

impl Topology {
    pub fn build(mesh: &Mesh) -> Self {
        Self::from_faces(mesh.n_vertices(), mesh.faces())
    }

    /// Same as `build`, for a face list whose indices are all below `n_vertices`.
    pub fn from_faces(n_vertices: usize, faces: &[Face]) -> Self {
        if n_vertices < u32::MAX as usize && 3 * faces.len() < u32::MAX as usize {
            Self::from_faces_packed(n_vertices, faces)
        } else {
            Self::from_faces_wide(n_vertices, faces)
        }
    }

    /// [`Topology::from_faces`] with each face side's sort key packed in one `u64` (larger
    /// vertex, then `3 * face + side`: the wide build's (larger vertex, face, side) order), and
    /// the vertex lists filled by plain loops in the wide build's order. The same topology;
    /// needs fewer than 2^32 vertices and face sides.
    fn from_faces_packed(n_vertices: usize, faces: &[Face]) -> Self {
        let (start, mut bucket) = packed_sides(n_vertices, faces);
        let mut edges: Vec<Edge> = Vec::with_capacity(bucket.len() / 2 + 1);
        let mut face_edges = vec![[NO_EDGE; 3]; faces.len()];
        for lo in 0..n_vertices {
            let sides = &mut bucket[start[lo] as usize..start[lo + 1] as usize];
            sides.sort_unstable();
            let mut i = 0;
            while i < sides.len() {
                let hi = (sides[i] >> 32) as usize;
                let ei = edges.len();
                let mut efaces = EdgeFaces::default();
                while i < sides.len() && (sides[i] >> 32) as usize == hi {
                    let side = (sides[i] & 0xffff_ffff) as usize;
                    let (fi, k) = (side / 3, side % 3);
                    // A face repeating a vertex may use one edge twice: list it once.
                    if efaces.last() != Some(&fi) {
                        efaces.push(fi);
                    }
                    face_edges[fi][k] = ei;
                    i += 1;
                }
                edges.push(Edge {
                    v: [lo, hi],
                    faces: efaces,
                });
            }
        }
        drop(bucket);
        // Faces around each vertex (a face's distinct corners, in face then corner order).
        let mut vf_start = vec![0usize; n_vertices + 1];
        for f in faces {
            for k in 0..3 {
                if !f[..k].contains(&f[k]) {
                    vf_start[f[k] + 1] += 1;
                }
            }
        }
        for i in 0..n_vertices {
            vf_start[i + 1] += vf_start[i];
        }
        let mut at = vf_start.clone();
        let mut vf = vec![0usize; vf_start[n_vertices]];
        for (fi, f) in faces.iter().enumerate() {
            for k in 0..3 {
                if !f[..k].contains(&f[k]) {
                    vf[at[f[k]]] = fi;
                    at[f[k]] += 1;
                }
            }
        }
        // Edges around each vertex, in edge order.
        let mut ve_start = vec![0usize; n_vertices + 1];
        for e in &edges {
            ve_start[e.v[0] + 1] += 1;
            ve_start[e.v[1] + 1] += 1;
        }
        for i in 0..n_vertices {
            ve_start[i + 1] += ve_start[i];
        }
        at.copy_from_slice(&ve_start);
        let mut ve = vec![0usize; ve_start[n_vertices]];
        for (ei, e) in edges.iter().enumerate() {
            for v in e.v {
                ve[at[v]] = ei;
                at[v] += 1;
            }
        }
        Self {
            n_vertices,
            faces: faces.to_vec(),
            edges,
            face_edges,
            vf_start,
            vf,
            ve_start,
            ve,
            components: std::sync::OnceLock::new(),
        }
    }

    /// [`Topology::from_faces`] on `usize` sort keys: any size (the reference the packed build
    /// is tested against).
    fn from_faces_wide(n_vertices: usize, faces: &[Face]) -> Self {
        // Bucket every face side by its smaller vertex (a counting sort), then sort each small
        // bucket by (larger vertex, face, side). Linear in the face count and cache-friendly,
        // where one global sort of all sides cost most of the build on 70,000 faces.
        let side = |f: &Face, k: usize| (f[k], f[(k + 1) % 3]);
        let mut start = vec![0usize; n_vertices + 1];
        for f in faces {
            for k in 0..3 {
                let (a, b) = side(f, k);
                if a != b {
                    start[a.min(b) + 1] += 1;
                }
            }
        }
        for i in 0..n_vertices {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        // (larger vertex, face, side) per smaller vertex.
        let mut bucket = vec![(0usize, 0usize, 0usize); start[n_vertices]];
        for (fi, f) in faces.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = side(f, k);
                if a != b {
                    let lo = a.min(b);
                    bucket[fill[lo]] = (a.max(b), fi, k);
                    fill[lo] += 1;
                }
            }
        }
        let mut edges: Vec<Edge> = Vec::with_capacity(bucket.len() / 2 + 1);
        let mut face_edges = vec![[NO_EDGE; 3]; faces.len()];
        for lo in 0..n_vertices {
            let sides = &mut bucket[start[lo]..start[lo + 1]];
            sides.sort_unstable();
            let mut i = 0;
            while i < sides.len() {
                let hi = sides[i].0;
                let ei = edges.len();
                let mut efaces = EdgeFaces::default();
                while i < sides.len() && sides[i].0 == hi {
                    let (_, fi, k) = sides[i];
                    // A face repeating a vertex may use one edge twice: list it once.
                    if efaces.last() != Some(&fi) {
                        efaces.push(fi);
                    }
                    face_edges[fi][k] = ei;
                    i += 1;
                }
                edges.push(Edge {
                    v: [lo, hi],
                    faces: efaces,
                });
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
            face_edges,
            vf_start,
            vf,
            ve_start,
            ve,
            components: std::sync::OnceLock::new(),
        }
    }

    /// The edges of face `f`'s three sides: side `k` joins `f[k]` and `f[(k + 1) % 3]`; `None`
    /// for a side whose two vertices are the same index.
    pub fn face_edges(&self, f: usize) -> [Option<usize>; 3] {
        self.face_edges[f].map(|e| (e != NO_EDGE).then_some(e))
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
        // One reused union-find buffer: this runs on every vertex of every uploaded mesh.
        let mut parent = Vec::new();
        (0..self.n_vertices)
            .filter(|&v| self.fan_count(v, &mut parent) > 1)
            .collect()
    }

    /// How many fans the faces around `v` form (0 for an isolated vertex); `parent` is scratch.
    fn fan_count(&self, v: usize, parent: &mut Vec<usize>) -> usize {
        let vfaces = self.vertex_faces(v);
        parent.clear();
        parent.extend(0..vfaces.len());
        let mut fans = vfaces.len();
        for &e in self.vertex_edges(v) {
            match self.edges[e].faces[..] {
                [f, g] => {
                    let i = vfaces
                        .iter()
                        .position(|&x| x == f)
                        .expect("edge face is at v");
                    let j = vfaces
                        .iter()
                        .position(|&x| x == g)
                        .expect("edge face is at v");
                    let (ri, rj) = (root(parent, i), root(parent, j));
                    if ri != rj {
                        parent[ri.max(rj)] = ri.min(rj);
                        fans -= 1;
                    }
                }
                // Faces are never joined across a non-manifold edge (see `vertex_fans`).
                [_] => {}
                _ => return fans.max(2),
            }
        }
        fans
    }

    /// The faces around `v` grouped into fans (faces joined through manifold edges at `v`),
    /// each fan in ascending face order and the fans ordered by their first face. `None` when `v`
    /// has no faces. Faces are never joined across a non-manifold edge, so a vertex on one always
    /// has several fans.
    pub fn vertex_fans(&self, v: usize) -> Option<Vec<Vec<usize>>> {
        let vfaces = self.vertex_faces(v);
        if vfaces.is_empty() {
            return None;
        }
        // Union-find over the positions in `vfaces`, joined across each manifold edge at v.
        let mut parent: Vec<usize> = (0..vfaces.len()).collect();
        for &e in self.vertex_edges(v) {
            if let [f, g] = self.edges[e].faces[..] {
                let i = vfaces
                    .iter()
                    .position(|&x| x == f)
                    .expect("edge face is at v");
                let j = vfaces
                    .iter()
                    .position(|&x| x == g)
                    .expect("edge face is at v");
                let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                parent[ri.max(rj)] = ri.min(rj);
            }
        }
        let mut fans: Vec<Vec<usize>> = Vec::new();
        let mut fan_of_root = vec![usize::MAX; vfaces.len()];
        let mut order: Vec<usize> = (0..vfaces.len()).collect();
        order.sort_unstable_by_key(|&i| vfaces[i]);
        for i in order {
            let r = root(&mut parent, i);
            if fan_of_root[r] == usize::MAX {
                fan_of_root[r] = fans.len();
                fans.push(Vec::new());
            }
            fans[fan_of_root[r]].push(vfaces[i]);
        }
        Some(fans)
    }

    /// Connected components over faces (faces sharing an edge): a label per face and the count.
    pub fn face_components(&self) -> (Vec<usize>, usize) {
        self.components().clone()
    }

    /// The number of [`Topology::face_components`].
    pub fn n_face_components(&self) -> usize {
        self.components().1
    }

    fn components(&self) -> &(Vec<usize>, usize) {
        self.components.get_or_init(|| self.label_face_components())
    }

    fn label_face_components(&self) -> (Vec<usize>, usize) {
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
                for e in self.face_edges[f] {
                    if e == NO_EDGE {
                        continue;
                    }
                    for &g in &self.edges[e].faces {
                        if label[g] == usize::MAX {
                            label[g] = count;
                            stack.push(g);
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
        walk_loops(self.n_vertices, self.edges.len(), &next, n_half)
    }
}

/// [`Topology::boundary_loops`] of a face list whose indices are all below `n_vertices`,
/// without the rest of the topology: the same loops, from the same vertex, in the same order.
/// The face sides are bucketed by their smaller vertex and sorted as the build sorts them, so
/// the edges come in the build's order, each with its first face and side.
pub fn boundary_loops_of(n_vertices: usize, faces: &[Face]) -> Vec<Vec<usize>> {
    if n_vertices >= u32::MAX as usize || 3 * faces.len() >= u32::MAX as usize {
        return Topology::from_faces(n_vertices, faces).boundary_loops();
    }
    let (start, mut bucket) = packed_sides(n_vertices, faces);
    let mut next: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_vertices];
    let (mut n_edges, mut n_half) = (0, 0);
    for lo in 0..n_vertices {
        let sides = &mut bucket[start[lo] as usize..start[lo + 1] as usize];
        sides.sort_unstable();
        let mut i = 0;
        while i < sides.len() {
            let hi = sides[i] >> 32;
            // The edge's first side (lowest face, then side) and whether another face uses it.
            let first = (sides[i] & 0xffff_ffff) as usize;
            let mut other_face = false;
            while i < sides.len() && sides[i] >> 32 == hi {
                other_face |= (sides[i] & 0xffff_ffff) as usize / 3 != first / 3;
                i += 1;
            }
            if !other_face {
                let (f, k) = (faces[first / 3], first % 3);
                next[f[k]].push((f[(k + 1) % 3], n_edges));
                n_half += 1;
            }
            n_edges += 1;
        }
    }
    drop(bucket);
    walk_loops(n_vertices, n_edges, &next, n_half)
}

/// Chains the directed boundary half-edges (`next[a]`: (b, edge) in edge order, `n_half` in
/// all, edges numbered below `n_edges`) into loops, from the lowest vertex on.
fn walk_loops(
    n_vertices: usize,
    n_edges: usize,
    next: &[Vec<(usize, usize)>],
    n_half: usize,
) -> Vec<Vec<usize>> {
    let mut used = vec![false; n_edges];
    let mut loops = Vec::new();
    let mut done = 0;
    for start in 0..n_vertices {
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

/// Union-find root with path halving.
fn root(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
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

    #[test]
    fn face_edges_and_fans_agree_with_the_edge_list() {
        let t = Topology::build(&square());
        for f in 0..2 {
            let face = t.faces()[f];
            for (k, e) in t.face_edges(f).iter().enumerate() {
                let e = e.expect("no repeated vertex");
                let (a, b) = (face[k], face[(k + 1) % 3]);
                assert_eq!(t.edges()[e].v, [a.min(b), a.max(b)]);
                assert!(t.edges()[e].faces.contains(&f));
            }
        }
        assert_eq!(t.vertex_fans(0), Some(vec![vec![0, 1]]));
        let d = Topology::from_faces(3, &[[0, 0, 1], [0, 1, 2]]);
        assert_eq!(d.face_edges(0)[0], None);
        assert_eq!(d.face_edges(0)[1], d.face_edges(0)[2]);
        assert_eq!(
            d.edges()[d.face_edges(0)[1].unwrap()].faces.to_vec(),
            vec![0, 1]
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
        /// The bucketed build agrees with a plain map from vertex pairs to faces, and fans
        /// partition the faces around each vertex.
        /// The packed build is the wide one, field by field.
        #[test]
        fn packed_build_is_the_wide_build(
            faces in proptest::collection::vec([0usize..12, 0usize..12, 0usize..12], 1..60)
        ) {
            let (a, b) = (
                Topology::from_faces_packed(14, &faces),
                Topology::from_faces_wide(14, &faces),
            );
            proptest::prop_assert_eq!(a.n_vertices, b.n_vertices);
            proptest::prop_assert_eq!(&a.faces, &b.faces);
            proptest::prop_assert_eq!(&a.edges, &b.edges);
            proptest::prop_assert_eq!(&a.face_edges, &b.face_edges);
            proptest::prop_assert_eq!(&a.vf_start, &b.vf_start);
            proptest::prop_assert_eq!(&a.vf, &b.vf);
            proptest::prop_assert_eq!(&a.ve_start, &b.ve_start);
            proptest::prop_assert_eq!(&a.ve, &b.ve);
        }

        /// Loops without the topology are the topology's, vertex for vertex.
        #[test]
        fn boundary_loops_of_the_faces_are_the_topologys(
            faces in proptest::collection::vec([0usize..30, 0usize..30, 0usize..30], 1..80)
        ) {
            proptest::prop_assert_eq!(
                boundary_loops_of(30, &faces),
                Topology::from_faces(30, &faces).boundary_loops()
            );
        }

        /// Components without the topology are the topology's, label for label.
        #[test]
        fn face_components_of_the_faces_are_the_topologys(
            faces in proptest::collection::vec([0usize..30, 0usize..30, 0usize..30], 1..80)
        ) {
            proptest::prop_assert_eq!(
                face_components_of(30, &faces),
                Topology::from_faces(30, &faces).face_components()
            );
        }

        #[test]
        fn build_matches_a_naive_edge_map(
            faces in proptest::collection::vec([0usize..12, 0usize..12, 0usize..12], 1..50)
        ) {
            let t = Topology::from_faces(12, &faces);
            let mut naive: std::collections::BTreeMap<[usize; 2], Vec<usize>> = Default::default();
            for (fi, f) in faces.iter().enumerate() {
                for k in 0..3 {
                    let (a, b) = (f[k], f[(k + 1) % 3]);
                    if a != b {
                        let e = naive.entry([a.min(b), a.max(b)]).or_default();
                        if !e.contains(&fi) {
                            e.push(fi);
                        }
                    }
                }
            }
            let built: Vec<([usize; 2], Vec<usize>)> =
                t.edges().iter().map(|e| (e.v, e.faces.to_vec())).collect();
            let want: Vec<([usize; 2], Vec<usize>)> = naive.into_iter().collect();
            proptest::prop_assert_eq!(built, want);
            for v in 0..12 {
                let mut around: Vec<usize> = t.vertex_faces(v).to_vec();
                around.sort_unstable();
                match t.vertex_fans(v) {
                    None => proptest::prop_assert!(around.is_empty()),
                    Some(fans) => {
                        let mut all: Vec<usize> = fans.concat();
                        all.sort_unstable();
                        proptest::prop_assert_eq!(all, around);
                        let non_manifold = t.non_manifold_vertices().contains(&v);
                        proptest::prop_assert_eq!(non_manifold, fans.len() > 1);
                    }
                }
            }
        }
    }
}
