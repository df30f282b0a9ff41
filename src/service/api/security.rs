//! The security model written into the OpenAPI document, from the same rules the guard
//! enforces (`middleware::required_scope`, `RouteTable`): the bearer scheme on every `/v1`
//! operation, 401 and 403 on each, 429 where a tenant limit applies, and `callback_url` on
//! every operation that queues a job.

use axum::http::Method;
use serde_json::{Value, json};
use utoipa::openapi::OpenApi;

use super::middleware::{RouteTable, is_method, is_open};

fn problem(description: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
    })
}

/// Adds the security scheme, responses and callback parameter to `doc`.
pub fn document(doc: &mut OpenApi, table: &RouteTable) {
    let Ok(mut v) = serde_json::to_value(&*doc) else {
        return;
    };
    v["components"]["securitySchemes"]["bearer"] = json!({
        "type": "http",
        "scheme": "bearer",
        "description": "An API key (`aorta-ssm keys create`), bound to one tenant and its scopes: \
            `read` may GET, `write` may also create, run and delete, `admin` may also manage \
            keys and read the audit log. Required on every /v1 operation once a key exists (or \
            with --require-auth)."
    });
    let mut bodies = Vec::new();
    if let Some(paths) = v["paths"].as_object_mut() {
        for (path, item) in paths.iter_mut() {
            if is_open(path) {
                continue;
            }
            let Some(ops) = item.as_object_mut() else {
                continue;
            };
            for (method, op) in ops.iter_mut().filter(|(m, _)| is_method(m)) {
                let Ok(m) = Method::from_bytes(method.to_ascii_uppercase().as_bytes()) else {
                    continue;
                };
                let scope =
                    super::middleware::required_scope(&m, path).map_or("read", |s| s.as_str());
                op["security"] = json!([{"bearer": []}]);
                let responses = &mut op["responses"];
                responses["401"] = problem(
                    "No API key, or one that is unknown or revoked (`WWW-Authenticate: Bearer`)",
                );
                responses["403"] = problem(&format!("The key lacks the `{scope}` scope"));
                let queuing = table.is_queuing(&m, path);
                if queuing || table.is_upload(&m, path) {
                    let mut r = problem(
                        "A per-tenant limit is reached (queued + running jobs, or stored bytes)",
                    );
                    r["headers"] = json!({"Retry-After": {
                        "description": "Seconds to wait before trying again",
                        "schema": {"type": "integer", "minimum": 0}
                    }});
                    responses["429"] = r;
                }
                if queuing {
                    if responses.get("400").is_none() {
                        responses["400"] = problem("Bad request, or a malformed `callback_url`");
                    }
                    if responses.get("422").is_none() {
                        responses["422"] = problem(
                            "`callback_url` refused: it does not resolve, or resolves to a \
                             loopback, link-local or private address the operator did not allow",
                        );
                    }
                    let params = op["parameters"].as_array().cloned().unwrap_or_default();
                    if !params.iter().any(|p| p["name"] == "callback_url") {
                        let mut params = params;
                        params.push(json!({
                            "name": "callback_url",
                            "in": "query",
                            "required": false,
                            "description": "Where to POST the job JSON when the job ends, signed \
                                `X-Aorta-Ssm-Signature: sha256=<hex HMAC-SHA256 of the body>` \
                                with the tenant's webhook secret. http(s) only; loopback, \
                                link-local and private addresses are refused unless the operator \
                                allows them. A JSON body may carry it as a top-level \
                                `callback_url` field instead.",
                            "schema": {"type": "string", "format": "uri", "maxLength": 2048}
                        }));
                        op["parameters"] = Value::Array(params);
                    }
                    if let Some(r) = op
                        .pointer("/requestBody/content/application~1json/schema/$ref")
                        .and_then(|r| r.as_str())
                    {
                        bodies.push(r.trim_start_matches("#/components/schemas/").to_string());
                    }
                }
            }
        }
    }
    for name in bodies {
        let schema = &mut v["components"]["schemas"][&name];
        if schema.get("properties").is_some() {
            schema["properties"]["callback_url"] = json!({
                "type": ["string", "null"],
                "format": "uri",
                "maxLength": 2048,
                "description": "Where to POST the job JSON when the job ends (see the \
                    `callback_url` query parameter)."
            });
        }
    }
    if let Ok(secured) = serde_json::from_value::<OpenApi>(v) {
        *doc = secured;
    }
}
