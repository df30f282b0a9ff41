//! Format recognition from the bytes alone: magic lines (PLY, VTK), binary STL size arithmetic,
//! the ASCII STL `solid` keyword, and OBJ keywords.

use super::{Format, obj, ply, stl, vtk};

/// The format the bytes are in, or `None` when nothing matches.
pub(super) fn detect(bytes: &[u8]) -> Option<Format> {
    if bytes.is_empty() {
        return None;
    }
    if ply::has_magic(bytes) {
        return Some(Format::Ply);
    }
    if vtk::has_magic(bytes) {
        return Some(Format::Vtk);
    }
    // Before the `solid` test: many binary STL headers begin with "solid".
    if stl::is_binary_by_size(bytes) || stl::looks_ascii(bytes) {
        return Some(Format::Stl);
    }
    if obj::looks_like(bytes) {
        return Some(Format::Obj);
    }
    // Binary data with room for an STL header but a count that disagrees with the size is most
    // likely a damaged binary STL; routing it there gives the precise count-mismatch error.
    let head = &bytes[..bytes.len().min(512)];
    if bytes.len() >= 84 && head.iter().any(|&b| b == 0 || b >= 0x80) {
        return Some(Format::Stl);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(bytes: &[u8], expected: Option<Format>) {
        assert_eq!(
            detect(bytes),
            expected,
            "{}",
            String::from_utf8_lossy(&bytes[..bytes.len().min(60)])
        );
    }

    #[test]
    fn recognises_each_format() {
        check(b"ply\nformat ascii 1.0\n", Some(Format::Ply));
        check(b"# vtk DataFile Version 3.0\nx\nASCII\n", Some(Format::Vtk));
        check(b"solid x\n facet normal 0 0 1\n", Some(Format::Stl));
        check(
            b"# made by hand\n\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
            Some(Format::Obj),
        );
        check(b"o thing\nv 0 0 0\n", Some(Format::Obj));
        check(b"hello world", None);
        check(b"", None);
    }

    #[test]
    fn binary_stl_starting_with_solid_is_binary_by_size() {
        let mut b = vec![0u8; 84 + 50];
        b[..5].copy_from_slice(b"solid");
        b[80] = 1;
        check(&b, Some(Format::Stl));
        // The same header with a wrong count is still routed to STL (then a count mismatch).
        b[80] = 2;
        check(&b, Some(Format::Stl));
    }
}
