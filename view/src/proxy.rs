//! The admin proxy: the page's model control, forwarded to the policy server's admin API
//! with the token this process keeps.

use crate::AdminLink;
use crate::server::Shared;
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use std::sync::Arc;

/// An answer of the view's API: the status and JSON body, the policy server's own when it
/// answered.
fn answer(status: StatusCode, body: serde_json::Value) -> Response {
    (status, Json(body)).into_response()
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    answer(status, serde_json::json!({ "error": message.into() }))
}

/// Forwards one request to the admin API and answers with what it said.
async fn forward(request: reqwest::RequestBuilder, what: &str) -> Response {
    match request.send().await {
        Ok(response) => {
            let status =
                StatusCode::from_u16(response.status().as_u16()).unwrap_or(StatusCode::BAD_GATEWAY);
            match response.json::<serde_json::Value>().await {
                Ok(body) => answer(status, body),
                Err(e) => error(
                    StatusCode::BAD_GATEWAY,
                    format!("the policy server's answer to {what} is not JSON: {e}"),
                ),
            }
        }
        Err(e) => error(
            StatusCode::BAD_GATEWAY,
            format!("the policy server did not answer {what}: {e}"),
        ),
    }
}

fn admin_of(shared: &Shared) -> Result<&AdminLink, Response> {
    shared.admin.as_ref().ok_or_else(|| {
        error(
            StatusCode::NOT_FOUND,
            "this view has no policy server to control (start it with --admin-url)",
        )
    })
}

pub(crate) async fn models_show(State(shared): State<Arc<Shared>>) -> Response {
    let admin = match admin_of(&shared) {
        Ok(a) => a,
        Err(r) => return r,
    };
    let url = format!("{}/v2/repository/index", admin.url.trim_end_matches('/'));
    forward(shared.http.get(url), "the repository index").await
}

/// The POST routes' guard against requests from pages of other origins.
fn same_page(headers: &HeaderMap) -> Result<(), Response> {
    match headers.get("x-hcswarm-view").and_then(|v| v.to_str().ok()) {
        Some("1") => Ok(()),
        _ => Err(error(
            StatusCode::FORBIDDEN,
            "model control needs the header x-hcswarm-view: 1 (sent by the view's own page)",
        )),
    }
}

fn authorized(
    admin: &AdminLink,
    request: reqwest::RequestBuilder,
) -> Result<reqwest::RequestBuilder, Response> {
    match &admin.token {
        Some(token) => Ok(request.bearer_auth(token)),
        None => Err(error(
            StatusCode::FORBIDDEN,
            "this view has no admin token (start it with --admin-token-file)",
        )),
    }
}

/// A version to activate.
#[derive(Debug, Deserialize)]
pub(crate) struct Activate {
    name: String,
    version: String,
}

/// A chunk of a URL path: the admin API refuses anything that is not a valid name anyway.
fn path_chunk(value: &str) -> Result<&str, Response> {
    hcswarm_core::check_chunk("bundle name or version", value)
        .map(|()| value)
        .map_err(|e| error(StatusCode::BAD_REQUEST, e.to_string()))
}

pub(crate) async fn model_activate(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
    Json(body): Json<Activate>,
) -> Response {
    let result = async {
        same_page(&headers)?;
        let admin = admin_of(&shared)?;
        let url = format!(
            "{}/v2/repository/models/{}/versions/{}/activate",
            admin.url.trim_end_matches('/'),
            path_chunk(&body.name)?,
            path_chunk(&body.version)?
        );
        authorized(admin, shared.http.post(url))
    }
    .await;
    match result {
        Ok(request) => {
            tracing::info!(
                name = body.name,
                version = body.version,
                "activation from the view"
            );
            forward(request, "the activation").await
        }
        Err(r) => r,
    }
}

pub(crate) async fn model_rollback(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
) -> Response {
    let result = (|| {
        same_page(&headers)?;
        let admin = admin_of(&shared)?;
        let url = format!("{}/v2/repository/rollback", admin.url.trim_end_matches('/'));
        authorized(admin, shared.http.post(url))
    })();
    match result {
        Ok(request) => {
            tracing::info!("rollback from the view");
            forward(request, "the rollback").await
        }
        Err(r) => r,
    }
}
