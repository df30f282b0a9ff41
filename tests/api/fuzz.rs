//! Property test of the upload endpoint: whatever bytes arrive (random, or a valid file cut
//! short or with bytes flipped), the answer is 2xx or a 4xx problem+json, never a 5xx, and the
//! server keeps serving.

use aorta_ssm::mesh::io::{Encoding, Format};
use proptest::prelude::*;

use crate::helpers::{TestApp, tube_bytes};

fn valid_files() -> Vec<(Vec<u8>, &'static str)> {
    let mut v = Vec::new();
    for format in Format::ALL {
        for encoding in [Encoding::Ascii, Encoding::Binary] {
            v.push((tube_bytes(format, encoding), format.content_type()));
        }
    }
    v
}

#[derive(Debug, Clone)]
enum Input {
    Random(Vec<u8>, Option<usize>),
    Mutated {
        file: usize,
        cut: f64,
        flips: Vec<(f64, u8)>,
        declare: bool,
    },
}

fn input() -> impl Strategy<Value = Input> {
    prop_oneof![
        (
            proptest::collection::vec(any::<u8>(), 0..600),
            proptest::option::of(0usize..8)
        )
            .prop_map(|(b, ct)| Input::Random(b, ct)),
        (
            0usize..8,
            0.0f64..1.0,
            proptest::collection::vec((0.0f64..1.0, any::<u8>()), 0..4),
            any::<bool>()
        )
            .prop_map(|(file, cut, flips, declare)| Input::Mutated {
                file,
                cut,
                flips,
                declare
            }),
    ]
}

#[test]
fn uploads_of_arbitrary_bytes_never_give_5xx() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let app = rt.block_on(TestApp::spawn());
    let files = valid_files();
    let config = ProptestConfig {
        cases: 64,
        ..ProptestConfig::default()
    };
    proptest!(config, |(inp in input())| {
        let (bytes, ct) = match inp {
            Input::Random(b, ct) => (b, ct.map(|i| files[i].1)),
            Input::Mutated { file, cut, flips, declare } => {
                let (mut b, ct) = files[file].clone();
                let n = ((b.len() as f64) * cut) as usize;
                b.truncate(n.max(1));
                for (at, byte) in flips {
                    let i = ((b.len() as f64) * at) as usize;
                    if i < b.len() {
                        b[i] = byte;
                    }
                }
                (b, declare.then_some(ct))
            }
        };
        let status = rt.block_on(async {
            let resp = app.upload(bytes, ct, "").await;
            let status = resp.status().as_u16();
            if status >= 400 {
                let ctype = resp.headers()["content-type"].to_str().unwrap().to_string();
                assert_eq!(ctype, "application/problem+json");
            }
            status
        });
        prop_assert!(status < 500, "server error {status}");
    });
    rt.block_on(app.assert_alive());
}
