//! Property tests for the mesh readers: random bytes and mutated valid files of every format
//! and encoding go to `read_any` and `read`; nothing may panic, and no single allocation may be
//! far larger than the input (a lying header must not reserve what the file cannot hold).
//!
//! A separate test binary because it installs a global allocator that records the largest
//! request per thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use aorta_ssm::mesh::Mesh;
use aorta_ssm::mesh::io::{Encoding, Format, ReadLimits, read, read_any, write};
use proptest::prelude::*;

struct Tracking;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|c| {
        if size > c.get() {
            c.set(size)
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged; only records sizes.
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Tracking = Tracking;

/// Every reader is fed `bytes`; the largest allocation any of them makes is bounded by a
/// small multiple of the input (a triangle is 24 bytes and takes at least 2 bytes of text;
/// vectors may double once more) plus a fixed allowance.
fn feed(bytes: &[u8]) {
    let limits = ReadLimits::default();
    let bound = 64 * bytes.len() + (1 << 20);
    LARGEST.with(|c| c.set(0));
    let _ = read_any(bytes, None, None, &limits);
    for format in Format::ALL {
        let _ = read(bytes, format, &limits);
        let _ = read_any(bytes, None, Some(format.content_type()), &limits);
    }
    let largest = LARGEST.with(|c| c.get());
    assert!(
        largest <= bound,
        "a {}-byte input caused a {largest}-byte allocation",
        bytes.len()
    );
}

#[test]
fn the_tracker_sees_large_allocations() {
    LARGEST.with(|c| c.set(0));
    let v: Vec<u8> = Vec::with_capacity(10 << 20);
    std::hint::black_box(&v);
    assert!(LARGEST.with(|c| c.get()) >= 10 << 20);
}

/// A header that announces 4 million vertices in a 150-byte file stays within the bound.
#[test]
fn a_lying_ply_header_does_not_reserve_for_its_claim() {
    feed(b"ply\nformat ascii 1.0\nelement vertex 4000000\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n");
}

const WRITERS: [(Format, Encoding); 6] = [
    (Format::Obj, Encoding::Ascii),
    (Format::Vtk, Encoding::Ascii),
    (Format::Ply, Encoding::Binary),
    (Format::Ply, Encoding::Ascii),
    (Format::Stl, Encoding::Binary),
    (Format::Stl, Encoding::Ascii),
];

fn coordinate() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-0.0),
        Just(1.0),
        (-1000i32..1000).prop_map(|i| i as f64 / 8.0),
        prop::num::f64::NORMAL.prop_map(|x| x.clamp(-1e30, 1e30)),
    ]
}

fn mesh() -> impl Strategy<Value = Mesh> {
    (3usize..10).prop_flat_map(|n| {
        (
            prop::collection::vec([coordinate(), coordinate(), coordinate()], n),
            prop::collection::vec([0..n, 0..n, 0..n], 1..14),
        )
            .prop_map(|(v, f)| Mesh::new(v, f).expect("indices are in range"))
    })
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
    DeleteLine(usize),
    /// Overwrites 4 bytes with a little- or big-endian number: lying counts and indices.
    Word(usize, u32, bool),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        (
            any::<usize>(),
            prop_oneof![
                prop::collection::vec(any::<u8>(), 1..8),
                prop::sample::select(vec![
                    b" 1e999".to_vec(),
                    b" nan".to_vec(),
                    b"\n".to_vec(),
                    b" -99999999999".to_vec(),
                    b" 4000000".to_vec(),
                    b"\nf 1 2 3\n".to_vec(),
                    b"\nOFFSETS vtktypeint64\n".to_vec(),
                ]),
            ]
        )
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::DeleteLine),
        (any::<usize>(), any::<u32>(), any::<bool>())
            .prop_map(|(i, w, be)| Mutation::Word(i, w, be)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match m {
        Mutation::Flip(i, b) => {
            if !bytes.is_empty() {
                bytes[i % n] ^= 1 << b;
            }
        }
        Mutation::Truncate(i) => bytes.truncate(i % n),
        Mutation::Insert(i, b) => {
            let at = (i % n).min(bytes.len());
            bytes.splice(at..at, b.iter().copied());
        }
        Mutation::DeleteLine(i) => {
            let starts: Vec<usize> = std::iter::once(0)
                .chain(
                    bytes
                        .iter()
                        .enumerate()
                        .filter(|(_, b)| **b == b'\n')
                        .map(|(k, _)| k + 1),
                )
                .filter(|&k| k < bytes.len())
                .collect();
            if let Some(&s) = starts.get(i % starts.len().max(1)) {
                let e = bytes[s..]
                    .iter()
                    .position(|&b| b == b'\n')
                    .map_or(bytes.len(), |k| s + k + 1);
                bytes.drain(s..e);
            }
        }
        Mutation::Word(i, w, be) => {
            if bytes.len() >= 4 {
                let at = i % (bytes.len() - 3);
                let b = if *be {
                    w.to_be_bytes()
                } else {
                    w.to_le_bytes()
                };
                bytes[at..at + 4].copy_from_slice(&b);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        feed(&bytes);
    }

    #[test]
    fn random_bodies_after_a_valid_magic_never_panic(
        head in prop::sample::select(vec![
            &b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"[..],
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
            b"# vtk DataFile Version 3.0\nt\nBINARY\nDATASET POLYDATA\nPOINTS 3 float\n",
            b"# vtk DataFile Version 5.1\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\nPOLYGONS ",
            b"solid x\nfacet normal 0 0 1\nouter loop\nvertex ",
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf ",
        ]),
        tail in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = head.to_vec();
        bytes.extend_from_slice(&tail);
        feed(&bytes);
    }

    #[test]
    fn mutated_valid_files_never_panic(
        m in mesh(),
        writer in 0usize..WRITERS.len(),
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let (format, encoding) = WRITERS[writer];
        let mut bytes = write(&m, format, encoding);
        // The unmutated file reads back with the same face count.
        let back = read(&bytes, format, &ReadLimits::default()).expect("a written file reads back");
        prop_assert_eq!(back.n_faces(), m.n_faces());
        for mu in &mutations {
            apply(&mut bytes, mu);
        }
        feed(&bytes);
    }
}
