//! The blob store on a real S3-compatible server process (moto's standalone server, installed
//! by `.ci/setup.d/35-s3.sh`, found via `AORTA_SSM_S3_SERVER`): put, get and delete under a
//! prefix; `/ready` answers 503 once the server is gone; two `serve` processes sharing one
//! bucket and one database keep a blob that an upload in one still needs while the other
//! deletes, and deleting one tenant's mesh leaves another tenant's identical upload intact.
//! Each test starts its own server on a free port. Without the server the tests print why they
//! skip, unless `AORTA_SSM_REQUIRE_TOOLS=1`.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::service::config::S3Options;
use aorta_ssm::service::store::BlobStore;
use bytes::Bytes;
use serde_json::Value;

use crate::helpers::{TestApp, free_port, problem, tube, wait_answering};

const BUCKET: &str = "aorta-ssm-s3-tests";

/// The S3 server binary, or `None` (with the reason printed) when this machine has none.
fn server_bin() -> Option<String> {
    match std::env::var("AORTA_SSM_S3_SERVER") {
        Ok(bin) if Path::new(&bin).exists() => Some(bin),
        _ => {
            let reason = "AORTA_SSM_S3_SERVER does not name an S3 server (.ci/setup.d/35-s3.sh)";
            assert!(
                std::env::var("AORTA_SSM_REQUIRE_TOOLS").as_deref() != Ok("1"),
                "AORTA_SSM_REQUIRE_TOOLS=1 but {reason}"
            );
            eprintln!("skipped: {reason}");
            None
        }
    }
}

/// A running S3 server process with one bucket; killed on drop.
struct S3Server {
    child: Child,
    endpoint: String,
}

impl S3Server {
    async fn start() -> Option<S3Server> {
        let bin = server_bin()?;
        let port = free_port();
        let child = Command::new(bin)
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the S3 server starts");
        let mut server = S3Server {
            child,
            endpoint: format!("http://127.0.0.1:{port}"),
        };
        let client = reqwest::Client::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(r) = client.get(&server.endpoint).send().await
                && r.status().is_success()
            {
                break;
            }
            assert!(
                server.child.try_wait().unwrap().is_none(),
                "the S3 server exited"
            );
            assert!(Instant::now() < deadline, "the S3 server did not answer");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        // This server takes unsigned bucket creation; the service never creates buckets.
        let r = client
            .put(format!("{}/{BUCKET}", server.endpoint))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success(), "create bucket: {}", r.status());
        Some(server)
    }

    fn options(&self) -> S3Options {
        S3Options {
            endpoint: Some(self.endpoint.clone()),
            region: Some("us-east-1".into()),
            access_key_id: Some("test".into()),
            secret_access_key: Some("test".into()),
            allow_http: Some(true),
        }
    }

    fn store(&self, prefix: &str) -> BlobStore {
        BlobStore::s3(BUCKET, prefix, &self.options()).expect("S3 store")
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        self.stop();
    }
}

fn obj(n_around: usize) -> Vec<u8> {
    io::write(&tube(n_around, 4), Format::Obj, Encoding::Ascii)
}

#[tokio::test]
async fn put_get_delete_under_a_prefix() {
    let Some(s3) = S3Server::start().await else {
        return;
    };
    let store = s3.store("team/a");
    store.ping().await.expect("an empty store is ready");
    let sha = "ab".repeat(32);
    assert!(!store.has_mesh(&sha).await.unwrap());
    assert_eq!(store.get_mesh(&sha).await.unwrap(), None);
    let bytes = Bytes::from(obj(12));
    store.put_mesh(&sha, bytes.clone()).await.unwrap();
    assert!(store.has_mesh(&sha).await.unwrap());
    assert_eq!(store.get_mesh(&sha).await.unwrap().as_ref(), Some(&bytes));
    // The keys live under the prefix, and only there.
    let root = s3.store("");
    let under = root.get(&format!("team/a/meshes/{sha}")).await.unwrap();
    assert_eq!(under.as_ref(), Some(&bytes));
    assert_eq!(root.get(&format!("meshes/{sha}")).await.unwrap(), None);
    assert!(!s3.store("team/b").has_mesh(&sha).await.unwrap());
    // Storing the same hash again is harmless.
    store.put_mesh(&sha, bytes.clone()).await.unwrap();
    // Artifacts: put overwrites, get, delete, absent delete is fine.
    store
        .put("models/m1.bin", Bytes::from_static(b"one"))
        .await
        .unwrap();
    store
        .put("models/m1.bin", Bytes::from_static(b"two"))
        .await
        .unwrap();
    assert_eq!(
        store.get("models/m1.bin").await.unwrap().as_deref(),
        Some(&b"two"[..])
    );
    store.delete("models/m1.bin").await.unwrap();
    assert_eq!(store.get("models/m1.bin").await.unwrap(), None);
    store.delete("models/m1.bin").await.unwrap();
    // A large blob (a single PUT, atomic) round-trips intact.
    let big = Bytes::from(
        (0..12_000_000u32)
            .map(|i| (i % 251) as u8)
            .collect::<Vec<u8>>(),
    );
    store.put("big/one", big.clone()).await.unwrap();
    assert_eq!(store.get("big/one").await.unwrap(), Some(big));
    store.delete_mesh(&sha).await.unwrap();
    assert!(!store.has_mesh(&sha).await.unwrap());
    store.delete_mesh(&sha).await.unwrap();
}

#[tokio::test]
async fn a_row_that_appears_during_a_removal_keeps_the_blob() {
    let Some(s3) = S3Server::start().await else {
        return;
    };
    let store = s3.store("race");
    let sha = "cd".repeat(32);
    let bytes = Bytes::from(obj(13));
    store.put_mesh(&sha, bytes.clone()).await.unwrap();
    // First count: no row; the second (after the delete): another process's upload committed
    // a row in between. The blob must be back, and no parked copy left.
    let calls = Arc::new(AtomicUsize::new(0));
    let counted = calls.clone();
    let gone = store
        .delete_mesh_unreferenced(&sha, move || {
            let n = counted.fetch_add(1, Ordering::SeqCst);
            async move { Ok(if n == 0 { 0 } else { 1 }) }
        })
        .await
        .unwrap();
    assert!(!gone);
    assert_eq!(calls.load(Ordering::SeqCst), 2);
    assert_eq!(store.get_mesh(&sha).await.unwrap(), Some(bytes.clone()));
    assert_eq!(store.parked_copies(&sha).await.unwrap(), 0);
    // A row from the start: nothing is touched.
    assert!(
        !store
            .delete_mesh_unreferenced(&sha, || async { Ok(1) })
            .await
            .unwrap()
    );
    assert!(store.has_mesh(&sha).await.unwrap());
    // No row at all: gone, with no parked copy left.
    assert!(
        store
            .delete_mesh_unreferenced(&sha, || async { Ok(0) })
            .await
            .unwrap()
    );
    assert!(!store.has_mesh(&sha).await.unwrap());
    assert_eq!(store.parked_copies(&sha).await.unwrap(), 0);
    // An upload whose blob a removal deleted after its put puts it back after its insert.
    store.ensure_mesh(&sha, bytes.clone()).await.unwrap();
    assert_eq!(store.get_mesh(&sha).await.unwrap(), Some(bytes));
}

#[tokio::test]
async fn ready_answers_503_once_the_s3_server_is_gone() {
    let Some(mut s3) = S3Server::start().await else {
        return;
    };
    let url = format!("s3://{BUCKET}/ready");
    let opts = s3.options();
    let app = TestApp::spawn_with(|c| {
        c.blob_url = Some(url);
        c.s3 = opts;
    })
    .await;
    let r = app.get("/ready").await;
    assert_eq!(r.status(), 200);
    let (_, m) = app.upload_ok(obj(14), Some("model/obj"), "").await;
    let sha = m["sha256"].as_str().unwrap();
    assert!(s3.store("ready").has_mesh(sha).await.unwrap());

    s3.stop();
    let started = Instant::now();
    let p = problem(app.get("/ready").await, 503).await;
    assert_eq!(p["code"], "not_ready");
    assert!(
        p["detail"].as_str().unwrap_or("").contains("blob store"),
        "{p}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "/ready took {:?}",
        started.elapsed()
    );
    // Liveness is not readiness: the process still answers.
    assert_eq!(app.get("/health").await.status(), 200);
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
}

/// `aorta-ssm keys create` for `tenant` on the shared database; returns the key.
fn create_key(data: &Path, db_url: &str, tenant: &str) -> String {
    let out = bin()
        .args([
            "keys",
            "create",
            "--tenant",
            tenant,
            "--scopes",
            "read,write",
        ])
        .arg("--data-dir")
        .arg(data)
        .args(["--database-url", db_url])
        .output()
        .expect("keys runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

/// A `serve` process on its own data directory, the shared database and the shared bucket.
struct Serve {
    child: Child,
    base: String,
}

impl Serve {
    async fn start(data: &Path, db_url: &str, s3: &S3Server, prefix: &str) -> Serve {
        let port = free_port();
        let log = std::fs::File::create(data.with_extension("log")).unwrap();
        let child = bin()
            .arg("serve")
            .args(["--bind", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(data)
            .args(["--database-url", db_url])
            .args(["--blob-url", &format!("s3://{BUCKET}/{prefix}")])
            .args(["--s3-endpoint", &s3.endpoint])
            .args([
                "--s3-access-key-id",
                "test",
                "--s3-secret-access-key",
                "test",
            ])
            .args(["--workers", "0"])
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .expect("serve starts");
        let mut serve = Serve {
            child,
            base: format!("http://127.0.0.1:{port}"),
        };
        wait_answering(&serve.base.clone(), "/ready", &mut serve.child).await;
        serve
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn upload(client: &reqwest::Client, base: &str, key: &str, bytes: Vec<u8>) -> Value {
    let r = client
        .post(format!("{base}/v1/meshes"))
        .bearer_auth(key)
        .header("content-type", "model/obj")
        .body(bytes)
        .send()
        .await
        .unwrap();
    let status = r.status();
    let body: Value = r.json().await.unwrap();
    assert!(status == 201 || status == 200, "upload: {status} {body}");
    body
}

async fn file_status(client: &reqwest::Client, base: &str, key: &str, id: &str) -> u16 {
    client
        .get(format!("{base}/v1/meshes/{id}/file?format=obj"))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

async fn delete(client: &reqwest::Client, base: &str, key: &str, id: &str) -> u16 {
    client
        .delete(format!("{base}/v1/meshes/{id}"))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

#[tokio::test]
async fn two_serve_processes_share_one_bucket_without_losing_a_blob() {
    let Some(s3) = S3Server::start().await else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (d1, d2) = (dir.path().join("one"), dir.path().join("two"));
    let db_url = format!("sqlite://{}", dir.path().join("shared.db").display());
    let key_a = create_key(&d1, &db_url, "hospital-a");
    let key_b = create_key(&d1, &db_url, "hospital-b");
    let prefix = "shared";
    let one = Serve::start(&d1, &db_url, &s3, prefix).await;
    let two = Serve::start(&d2, &db_url, &s3, prefix).await;
    let store = s3.store(prefix);
    let client = reqwest::Client::new();

    // The same bytes uploaded at once by two tenants through the two processes.
    for k in 0..4 {
        let bytes = obj(20 + k);
        let (a, b) = tokio::join!(
            upload(&client, &one.base, &key_a, bytes.clone()),
            upload(&client, &two.base, &key_b, bytes.clone()),
        );
        let sha = a["sha256"].as_str().unwrap().to_string();
        assert_eq!(b["sha256"], a["sha256"]);
        assert_ne!(a["id"], b["id"]);
        assert_eq!(
            store.get_mesh(&sha).await.unwrap().as_deref(),
            Some(&bytes[..])
        );
        // Deleting tenant A's mesh (in one process) leaves tenant B's identical upload intact
        // (read through the other).
        let (a_id, b_id) = (a["id"].as_str().unwrap(), b["id"].as_str().unwrap());
        assert_eq!(delete(&client, &one.base, &key_a, a_id).await, 204);
        assert_eq!(file_status(&client, &two.base, &key_b, b_id).await, 200);
        assert_eq!(file_status(&client, &one.base, &key_b, b_id).await, 200);
        assert_eq!(file_status(&client, &one.base, &key_a, a_id).await, 404);
        assert!(store.has_mesh(&sha).await.unwrap());
        // The last one takes the blob with it.
        assert_eq!(delete(&client, &two.base, &key_b, b_id).await, 204);
        assert!(!store.has_mesh(&sha).await.unwrap());
        assert_eq!(store.parked_copies(&sha).await.unwrap(), 0);
    }

    // One process deletes the last mesh of some bytes while the other uploads the same bytes
    // for another tenant: whichever order the steps interleave in, the new mesh keeps its file.
    for k in 0..12 {
        let bytes = obj(30 + k);
        let a = upload(&client, &one.base, &key_a, bytes.clone()).await;
        let a_id = a["id"].as_str().unwrap();
        let (deleted, b) = tokio::join!(
            delete(&client, &one.base, &key_a, a_id),
            upload(&client, &two.base, &key_b, bytes.clone()),
        );
        assert_eq!(deleted, 204);
        let b_id = b["id"].as_str().unwrap();
        let sha = b["sha256"].as_str().unwrap();
        assert_eq!(
            store.get_mesh(sha).await.unwrap().as_deref(),
            Some(&bytes[..]),
            "round {k}: the blob of a live mesh is gone"
        );
        assert_eq!(file_status(&client, &one.base, &key_b, b_id).await, 200);
        assert_eq!(store.parked_copies(sha).await.unwrap(), 0);
    }
}
