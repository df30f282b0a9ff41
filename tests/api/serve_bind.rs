//! The binary as an operator runs it: `serve` bound beyond loopback refuses to start without a
//! key and says how to make one; `keys create` prints the key alone; with it the server serves
//! and enforces; `keys revoke` takes effect on the next request; neither the database nor the
//! log holds the key or a client-given name; a webhook pending when the server is killed
//! (SIGKILL) is delivered after the restart.

use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::helpers::{free_port, keys, wait_answering};
use crate::security_helpers::{Receiver, contains, files_under};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
}

/// Starts `serve` with its stdout and stderr in `log`.
fn serve(data: &Path, bind: &str, log: &Path, extra: &[&str]) -> Child {
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    bin()
        .arg("serve")
        .arg("--bind")
        .arg(bind)
        .arg("--data-dir")
        .arg(data)
        .args(crate::helpers::database_args(data))
        .args(extra)
        .env("RUST_LOG", "debug")
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .expect("serve starts")
}

#[tokio::test]
async fn serve_beyond_loopback_needs_a_key_and_enforces_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let log = dir.path().join("serve.log");
    let port = free_port();
    let bind = format!("0.0.0.0:{port}");

    let out = bin()
        .args(["serve", "--bind", &bind, "--data-dir"])
        .arg(&data)
        .args(crate::helpers::database_args(&data))
        .output()
        .unwrap();
    assert!(!out.status.success(), "serve started without a key");
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains("aorta-ssm keys create --tenant"),
        "no hint: {msg}"
    );

    let out = keys(
        &data,
        &["create", "--tenant", "cardiology", "--scopes", "read,write"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "the key alone: {stdout:?}");
    let key = lines[0].to_string();
    assert!(key.starts_with("assk_") && key.len() == 69, "{key}");
    let bad = keys(&data, &["create", "--tenant", "x y", "--scopes", "read"]);
    assert!(!bad.status.success());
    let bad = keys(&data, &["create", "--tenant", "x", "--scopes", "root"]);
    assert!(!bad.status.success());

    let listed = String::from_utf8(keys(&data, &["list"]).stdout).unwrap();
    assert!(!listed.contains(&key), "keys list shows the key");
    let row = listed
        .lines()
        .find(|l| l.contains("cardiology"))
        .expect("listed");
    let key_id = row.split('\t').next().unwrap().to_string();
    assert!(row.contains("read,write"), "{row}");

    let mut child = serve(&data, &bind, &log, &[]);
    let base = format!("http://127.0.0.1:{port}");
    wait_answering(&base, "/health", &mut child).await;
    let client = reqwest::Client::new();
    let r = client
        .get(format!("{base}/v1/meshes"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let r = client
        .get(format!("{base}/v1/meshes"))
        .bearer_auth(&key)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let mesh = aorta_ssm::mesh::io::write(
        &crate::helpers::tube(12, 4),
        aorta_ssm::mesh::io::Format::Obj,
        aorta_ssm::mesh::io::Encoding::Ascii,
    );
    let r = client
        .post(format!("{base}/v1/meshes?name=Secret-Patient-Name"))
        .bearer_auth(&key)
        .header("content-type", "model/obj")
        .body(mesh)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let revoked = keys(&data, &["revoke", &key_id]);
    assert!(revoked.status.success());
    let r = client
        .get(format!("{base}/v1/meshes"))
        .bearer_auth(&key)
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        401,
        "revocation takes effect on the next request"
    );
    let audit = String::from_utf8(
        bin()
            .arg("audit")
            .arg("--data-dir")
            .arg(&data)
            .args(crate::helpers::database_args(&data))
            .output()
            .unwrap()
            .stdout,
    )
    .unwrap();
    let first: Value = serde_json::from_str(audit.lines().next().expect("an audit line")).unwrap();
    assert_eq!(first["route"], "/v1/meshes");
    assert_eq!(first["key_id"], key_id.as_str());
    assert!(!audit.contains("Secret-Patient-Name"));
    child.kill().unwrap();
    child.wait().unwrap();

    let log_text = std::fs::read_to_string(&log).unwrap();
    assert!(
        log_text.contains("request_id"),
        "requests are logged: {log_text}"
    );
    assert!(
        !log_text.contains(&key) && !log_text.contains(&key[5..]),
        "the log holds the key"
    );
    assert!(
        !log_text.contains("Secret-Patient-Name"),
        "the log holds a client-given name"
    );
    for (path, bytes) in files_under(&data) {
        assert!(
            !contains(&bytes, key.as_bytes()),
            "{} holds the key",
            path.display()
        );
        assert!(
            !contains(&bytes, key[5..].as_bytes()),
            "{} holds the key",
            path.display()
        );
    }
}

#[tokio::test]
async fn a_delivery_pending_at_sigkill_is_sent_after_the_restart() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let log = dir.path().join("serve.log");
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let base = format!("http://{bind}");
    let rx = Receiver::start(vec![500; 1000]).await;
    let extra = [
        "--webhook-allow",
        "127.0.0.1",
        "--webhook-backoff-secs",
        "1",
    ];
    let mut child = serve(&data, &bind, &log, &extra);
    wait_answering(&base, "/health", &mut child).await;
    let client = reqwest::Client::new();
    let mesh = aorta_ssm::mesh::io::write(
        &crate::helpers::tube(12, 4),
        aorta_ssm::mesh::io::Format::Obj,
        aorta_ssm::mesh::io::Encoding::Ascii,
    );
    let m: Value = client
        .post(format!("{base}/v1/meshes"))
        .header("content-type", "model/obj")
        .body(mesh)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let id = m["id"].as_str().unwrap();
    let r = client
        .post(format!(
            "{base}/v1/meshes/{id}/report?callback_url={}",
            url::form_urlencoded::byte_serialize(rx.url.as_bytes()).collect::<String>()
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.unwrap();
    let job_id = job["id"].as_str().unwrap().to_string();
    // Two failed attempts recorded (back-off 1 s, then 2 s): kill in the quiet gap after them.
    assert!(rx.wait_for(2, 30).await.len() >= 2, "failed attempts");
    tokio::time::sleep(Duration::from_millis(300)).await;
    child.kill().unwrap(); // SIGKILL: no graceful shutdown
    child.wait().unwrap();
    let before = rx.received().len();
    rx.script.lock().unwrap().clear(); // the receiver recovers

    let mut child = serve(&data, &bind, &log, &extra);
    wait_answering(&base, "/health", &mut child).await;
    let got = rx.wait_for(before + 1, 30).await;
    assert!(got.len() > before, "not delivered after the restart");
    let j: Value = client
        .get(format!("{base}/v1/jobs/{job_id}"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut j = j;
    while j["webhook"]["state"] != "delivered" && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
        j = client
            .get(format!("{base}/v1/jobs/{job_id}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
    }
    assert_eq!(j["webhook"]["state"], "delivered", "{j}");
    assert_eq!(j["webhook"]["last_status"], 200);
    child.kill().unwrap();
    child.wait().unwrap();
}
