//! The dashboard in a real browser: starts the server with its worker pool and an API key (so
//! keys are enforced on every `/v1` request, as on a hospital's server) and runs
//! `tests/browser/dashboard.js` (playwright-core driving Debian's Chromium), which sees the page
//! ask for the key, enters it, uploads three synthetic aortas, trains, moves a mode slider,
//! preprocesses, fits and writes the README's screenshots to `docs/`; every request the page
//! makes after that must carry the key (a 401 is a console error, which fails the run). Skips with a reason when node, playwright-core or Chromium is missing,
//! unless `AORTA_SSM_REQUIRE_TOOLS=1`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::synth::{SynthOptions, generate};

use crate::helpers::TestApp;

fn required() -> bool {
    std::env::var("AORTA_SSM_REQUIRE_TOOLS").is_ok_and(|v| v == "1")
}

/// Skips (returns `None`) with a printed reason, or fails when the tools are required.
fn missing(reason: String) -> Option<BrowserTools> {
    assert!(!required(), "AORTA_SSM_REQUIRE_TOOLS=1 but {reason}");
    eprintln!("skipping the browser test: {reason}");
    None
}

struct BrowserTools {
    node: PathBuf,
    /// The `node_modules` folder holding playwright-core.
    modules: PathBuf,
    chromium: PathBuf,
}

fn on_path(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(name))
            .find(|p| p.is_file())
    })
}

/// node (`AORTA_SSM_NODE` or PATH), playwright-core (`AORTA_SSM_NODE_MODULES`, set by
/// `.ci/setup.d/20-node.sh`, or `tests/browser/node_modules`), Chromium (`AORTA_SSM_CHROMIUM`
/// or `/usr/bin/chromium`).
fn browser_tools() -> Option<BrowserTools> {
    let node = match std::env::var_os("AORTA_SSM_NODE") {
        Some(p) => PathBuf::from(p),
        None => match on_path("node") {
            Some(p) => p,
            None => return missing("node is not on PATH (set AORTA_SSM_NODE)".into()),
        },
    };
    let modules = std::env::var_os("AORTA_SSM_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/node_modules")
        });
    if !modules.join("playwright-core/package.json").is_file() {
        return missing(format!(
            "playwright-core is not installed in {} (run `npm ci` in tests/browser or set \
             AORTA_SSM_NODE_MODULES)",
            modules.display()
        ));
    }
    let chromium = std::env::var_os("AORTA_SSM_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if !chromium.is_file() {
        return missing(format!(
            "no Chromium at {} (apt-get install chromium, or set AORTA_SSM_CHROMIUM)",
            chromium.display()
        ));
    }
    Some(BrowserTools {
        node,
        modules,
        chromium,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_trains_moves_a_mode_and_shows_a_fit_in_chromium() {
    let Some(tools) = browser_tools() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for seed in 1..=3u64 {
        let aorta = generate(&SynthOptions {
            target_faces: 20_000,
            ..SynthOptions::with_seed(seed)
        })
        .expect("synth");
        let path = dir.path().join(format!("synthetic-aorta-{seed}.obj"));
        std::fs::write(&path, io::write(&aorta.mesh, Format::Obj, Encoding::Ascii)).unwrap();
        files.push(path.to_string_lossy().into_owned());
    }
    // The real worker pool: jobs run as the page watches, as in production. A key exists, so
    // the server enforces keys from the first request.
    let app = TestApp::spawn_with(|c| c.workers = 2).await;
    let (_, key) = crate::security_helpers::make_key(&app, "radiology", "read,write").await;
    assert_eq!(
        app.get("/v1/meshes").await.status(),
        401,
        "keys are enforced"
    );
    let shots = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs");
    std::fs::create_dir_all(&shots).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/dashboard.js");
    let child = tokio::process::Command::new(&tools.node)
        .arg(&script)
        .env("NODE_PATH", &tools.modules)
        .env("DASHBOARD_URL", &app.base)
        .env("DASHBOARD_FILES", serde_json::to_string(&files).unwrap())
        .env("DASHBOARD_SHOTS", &shots)
        .env("CHROMIUM", &tools.chromium)
        .env("DASHBOARD_KEY", &key)
        .kill_on_drop(true)
        .output();
    let out = tokio::time::timeout(Duration::from_secs(900), child)
        .await
        .expect("the browser test finishes within 15 minutes")
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    eprintln!("{stderr}");
    assert!(
        out.status.success(),
        "the browser test failed:\n{stdout}\n{stderr}"
    );
    for shot in [
        "dashboard-model.png",
        "dashboard-fit.png",
        "dashboard-preprocess.png",
    ] {
        let bytes = std::fs::read(shots.join(shot)).expect("screenshot written");
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{shot} is a PNG");
    }
    app.assert_alive().await;
}
