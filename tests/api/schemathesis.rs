//! The API as schemathesis sees it: every operation of the served OpenAPI document, generated
//! valid and invalid inputs, `--checks all` (server errors, undocumented statuses and content
//! types, response schemas, invalid data accepted, valid data refused, requests without the
//! key accepted, ...) against a live server holding one tenant's model and key. The document
//! declares the bounds the handlers enforce, so the run finds nothing.
//!
//! The tool: `AORTA_SSM_SCHEMATHESIS` (an executable), else `$AORTA_SSM_PYTHON -m
//! schemathesis`, else `schemathesis` on PATH. Absent, the test says why and passes, unless
//! `AORTA_SSM_REQUIRE_TOOLS=1` (CI), where it fails.

use std::path::PathBuf;
use std::process::Command;

use crate::helpers::TestApp;
use crate::model_fixture::{import, synth_model};

fn schemathesis() -> Option<Command> {
    let works = |c: Command| -> Option<Command> {
        let ok = Command::new(c.get_program())
            .args(c.get_args())
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success());
        ok.then_some(c)
    };
    if let Some(exe) = std::env::var_os("AORTA_SSM_SCHEMATHESIS") {
        return works(Command::new(exe));
    }
    if let Some(py) = std::env::var_os("AORTA_SSM_PYTHON") {
        let mut c = Command::new(py);
        c.args(["-m", "schemathesis.cli"]);
        if let Some(c) = works(c) {
            return Some(c);
        }
    }
    works(Command::new("schemathesis"))
}

/// Bodies that are mesh or model files: every byte string is schema-valid, but only a real
/// mesh or model file is acceptable, which no schema can say. For these two operations 400
/// (unreadable), 415 (format not recognised) and 422 (not a usable mesh or model) are the
/// right answers to valid-looking bytes; every other check, and every other operation, keeps
/// schemathesis' defaults.
///
/// `POST /v1/models/{id}/samples` also takes 422: how many coefficients a model takes, and
/// that a mesh format holds one sample, depend on the model and on the query, which no schema
/// of the body can say. The lists keep schemathesis' defaults otherwise (401, 403, 429).
const CONFIG: &str = r#"
[[operations]]
include-path = "/v1/meshes"
include-method = "POST"
checks.positive_data_acceptance.expected-statuses = ["2xx", "400", "401", "403", "404", "409", "413", "415", "422", "429"]

[[operations]]
include-path = "/v1/models/import"
include-method = "POST"
checks.positive_data_acceptance.expected-statuses = ["2xx", "400", "401", "403", "404", "409", "413", "422", "429"]

# A job route refuses a schema-valid callback_url whose host does not resolve (422): whether a
# name resolves is no schema's to say.
[[operations]]
include-path-regex = "^/v1/(meshes/\\{id\\}/(report|preprocess)|models/\\{id\\}/fit|models)$"
include-method = "POST"
checks.positive_data_acceptance.expected-statuses = ["2xx", "400", "401", "403", "404", "409", "413", "415", "422", "429"]

# Revoking the run's own key would turn every later request into a 401 (revocation is tested
# in tests/api/auth.rs and serve_bind.rs).
[[operations]]
include-path = "/v1/keys/{id}"
include-method = "DELETE"
enabled = false

[[operations]]
include-path = "/v1/models/{id}/samples"
include-method = "POST"
checks.positive_data_acceptance.expected-statuses = ["2xx", "401", "403", "404", "409", "422", "429"]
"#;

/// `failures="N"` and `errors="N"` of the JUnit report's test suites, summed.
fn junit_count(xml: &str, attr: &str) -> usize {
    let key = format!(" {attr}=\"");
    xml.match_indices("<testsuite ")
        .filter_map(|(at, _)| {
            let tag = &xml[at..at + xml[at..].find('>')?];
            let v = &tag[tag.find(&key)? + key.len()..];
            v[..v.find('"')?].parse::<usize>().ok()
        })
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_no_failures_with_all_checks() {
    let Some(mut cmd) = schemathesis() else {
        let why = "schemathesis not found (AORTA_SSM_SCHEMATHESIS, AORTA_SSM_PYTHON or PATH)";
        assert!(
            std::env::var("AORTA_SSM_REQUIRE_TOOLS").as_deref() != Ok("1"),
            "{why}, and AORTA_SSM_REQUIRE_TOOLS=1"
        );
        eprintln!("skipped: {why}");
        return;
    };
    let app = TestApp::spawn().await;
    // A ready model, so the model routes have something to find besides 404s.
    import(&app, &synth_model(4, [9, 7])).await;
    // Then the tenant's key: from here on the server enforces keys, and schemathesis sends
    // this one (its `ignored_auth` check tries every operation without it and expects 401).
    let (_, key) = crate::security_helpers::make_key(
        &app,
        aorta_ssm::service::api::tenant::Tenant::DEFAULT,
        "read,write,admin",
    )
    .await;
    assert_eq!(app.get("/v1/models").await.status(), 401);
    let dir = tempfile::tempdir().unwrap();
    let junit: PathBuf = dir.path().join("junit.xml");
    let config = dir.path().join("schemathesis.toml");
    std::fs::write(&config, CONFIG).unwrap();
    cmd.arg("--config-file")
        .arg(&config)
        .arg("run")
        .arg(app.url("/openapi.json"))
        .args(["--checks", "all", "--max-examples", "25", "--seed", "12"])
        .arg("--header")
        .arg(format!("Authorization: Bearer {key}"))
        .args(["--workers", "1", "--no-color", "--request-timeout", "30"])
        .args(["--generation-database", "none", "--report", "junit"])
        .arg("--report-junit-path")
        .arg(&junit)
        .current_dir(dir.path());
    let out = tokio::task::spawn_blocking(move || cmd.output())
        .await
        .unwrap()
        .expect("schemathesis runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let xml = std::fs::read_to_string(&junit).unwrap_or_default();
    let (failures, errors) = (junit_count(&xml, "failures"), junit_count(&xml, "errors"));
    println!("schemathesis --checks all: {failures} failures, {errors} errors");
    assert!(
        out.status.success() && failures == 0 && errors == 0 && !xml.is_empty(),
        "schemathesis found problems ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    app.assert_alive().await;
}
