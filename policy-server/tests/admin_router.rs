//! The admin API's router without a socket (`tower::ServiceExt::oneshot`): health, the
//! token, an upload refused before anything changes, and the OpenAPI document; the real
//! socket and the real client are `server.rs`'s.

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use hcswarm_policy_server::admin::{AdminState, MAX_CONCURRENT_UPLOADS, router};
use hcswarm_policy_server::{Metrics, Repository, ServiceShared};
use http_body_util::BodyExt;
use std::sync::Arc;
use tower::ServiceExt;

const TOKEN: &str = "router-token";

fn app(repository: &std::path::Path) -> axum::Router {
    let service = Arc::new(ServiceShared {
        active: Default::default(),
        metrics: Metrics::default(),
        last_observation: Default::default(),
        fault: Default::default(),
        serving: std::sync::atomic::AtomicBool::new(true),
        reproducible: false,
    });
    router(Arc::new(AdminState {
        service,
        repository: Repository::open(repository).unwrap(),
        token: TOKEN.into(),
        lock: tokio::sync::Mutex::new(()),
        uploads: tokio::sync::Semaphore::new(MAX_CONCURRENT_UPLOADS),
        max_upload_bytes: 1 << 20,
    }))
}

async fn call(app: axum::Router, request: Request<Body>) -> (StatusCode, serde_json::Value) {
    let response = app.oneshot(request).await.unwrap();
    let status = response.status();
    let body = response.into_body().collect().await.unwrap().to_bytes();
    (status, serde_json::from_slice(&body).unwrap_or_default())
}

fn get(path: &str) -> Request<Body> {
    Request::get(path).body(Body::empty()).unwrap()
}

#[tokio::test]
async fn a_server_without_a_bundle_is_live_but_not_ready() {
    let dir = tempfile::tempdir().unwrap();
    let (status, body) = call(app(dir.path()), get("/v2/health/live")).await;
    assert_eq!(
        (status, &body["live"]),
        (StatusCode::OK, &serde_json::json!(true))
    );
    let (status, body) = call(app(dir.path()), get("/v2/health/ready")).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert_eq!(body["error"], "no active bundle");
}

#[tokio::test]
async fn mutating_calls_need_the_token_and_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let rollback = |token: Option<&str>| {
        let mut request = Request::post("/v2/repository/rollback");
        if let Some(t) = token {
            request = request.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        request.body(Body::empty()).unwrap()
    };
    let (status, body) = call(app(dir.path()), rollback(None)).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(body["error"], "missing bearer token");
    let (status, body) = call(app(dir.path()), rollback(Some("guess"))).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(body["error"], "wrong bearer token");
    // With the token the rollback is refused for what it is: nothing to roll back to.
    let (status, body) = call(app(dir.path()), rollback(Some(TOKEN))).await;
    assert!(status.is_client_error(), "{status} {body}");
    assert!(body["error"].is_string(), "{body}");
}

#[tokio::test]
async fn a_malformed_upload_is_refused_and_the_repository_stays_empty() {
    let dir = tempfile::tempdir().unwrap();
    let request = Request::post("/v2/repository/models/m/versions/1")
        .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
        .header(header::CONTENT_TYPE, "multipart/form-data; boundary=x")
        .body(Body::from("--x\r\nnot a part\r\n--x--\r\n"))
        .unwrap();
    let (status, body) = call(app(dir.path()), request).await;
    assert!(status.is_client_error(), "{status} {body}");
    assert!(body["error"].is_string(), "{body}");
    let index = Request::post("/v2/repository/index")
        .body(Body::empty())
        .unwrap();
    let (status, body) = call(app(dir.path()), index).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body, serde_json::json!([]), "nothing was added");
}

#[tokio::test]
async fn the_openapi_document_names_every_route() {
    let dir = tempfile::tempdir().unwrap();
    let (status, body) = call(app(dir.path()), get("/openapi.json")).await;
    assert_eq!(status, StatusCode::OK);
    let paths = body["paths"].as_object().expect("paths");
    for path in [
        "/v2/health/live",
        "/v2/health/ready",
        "/v2/repository/index",
        "/v2/repository/rollback",
        "/metrics",
    ] {
        assert!(paths.contains_key(path), "{path} is not documented");
    }
}
