//! Tidy checks that keep the architecture true: the domain core never imports the service layer or
//! any I/O, async, HTTP or SQL crate (ARCHITECTURE.md, "Invariants").

use std::path::{Path, PathBuf};

/// Folders of the pure domain core, below `service` in the floor order.
const CORE: &[&str] = &[
    "mesh",
    "linalg",
    "spline",
    "param",
    "preprocess",
    "ssm",
    "synth",
    "export",
    "render",
];

/// What a core file may not mention.
const FORBIDDEN: &[&str] = &[
    "crate::service",
    "crate::cli",
    "crate::bench",
    "axum::",
    "sqlx::",
    "tokio::",
    "object_store::",
    "reqwest::",
    "std::fs::",
    "std::net::",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Files that are whole test modules: declared `#[cfg(test)] mod name;` by their parent.
fn test_only_files(files: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        // Child modules of `a/mod.rs` live in `a/`; those of `a/b.rs` in `a/b/`.
        let stem = file.file_stem().unwrap().to_string_lossy();
        let dir = if stem == "mod" || stem == "lib" {
            file.parent().unwrap().to_path_buf()
        } else {
            file.with_extension("")
        };
        for (i, line) in lines.iter().enumerate() {
            if *line != "#[cfg(test)]" {
                continue;
            }
            let Some(next) = lines.get(i + 1) else {
                continue;
            };
            let decl = next
                .trim_start_matches("pub(crate) ")
                .trim_start_matches("pub ");
            if let Some(name) = decl.strip_prefix("mod ").and_then(|r| r.strip_suffix(';')) {
                out.push(dir.join(format!("{name}.rs")));
                out.push(dir.join(name).join("mod.rs"));
            }
        }
    }
    out
}

#[test]
fn domain_core_does_not_import_service_or_io() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut violations = Vec::new();
    for floor in CORE {
        let mut files = Vec::new();
        rust_files(&src.join(floor), &mut files);
        let tests = test_only_files(&files);
        for file in files.iter().filter(|f| !tests.contains(f)) {
            let text = std::fs::read_to_string(file).unwrap();
            // Tests beside the code may read fixtures from disk.
            let body = text.split("#[cfg(test)]").next().unwrap_or("");
            for (n, line) in body.lines().enumerate() {
                if line.trim_start().starts_with("//") {
                    continue;
                }
                for f in FORBIDDEN {
                    if line.contains(f) {
                        violations.push(format!("{}:{}: {}", file.display(), n + 1, f));
                    }
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "the domain core crosses a layer:\n{}",
        violations.join("\n")
    );
}

#[test]
fn every_source_file_starts_with_a_module_doc() {
    let mut files = Vec::new();
    rust_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    let missing: Vec<_> = files
        .iter()
        .filter(|f| {
            !std::fs::read_to_string(f)
                .unwrap()
                .trim_start()
                .starts_with("//!")
        })
        .map(|f| f.display().to_string())
        .collect();
    assert!(
        missing.is_empty(),
        "files without a `//!` header:\n{}",
        missing.join("\n")
    );
}
