//! The admin API (axum): health, repository, upload, activation, rollback, deletion,
//! metrics and the OpenAPI document. Mutating calls need the bearer token; admin
//! operations are serialised and a concurrent one gets 409.

use crate::repository::{BundleId, Repository, RepositoryError, RepositoryState};
use crate::service::{ActiveBundle, ServiceShared};
use axum::extract::{DefaultBodyLimit, Multipart, Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use hcswarm_bundle::{BundleFiles, read_bundle};
use hcswarm_inference::Engine;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;

/// The OpenAPI 3 document of this API.
pub const OPENAPI: &str = include_str!("../openapi.json");

/// Most files an upload may carry.
const MAX_UPLOAD_FILES: usize = 32;

/// Uploads received at once; more wait their turn (each holds up to the upload limit in
/// memory while it streams).
pub const MAX_CONCURRENT_UPLOADS: usize = 2;

/// Longest an upload may take to arrive; a slower one is refused (408) and nothing of it
/// is kept.
pub const UPLOAD_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

/// Everything the handlers share.
pub struct AdminState {
    pub service: Arc<ServiceShared>,
    pub repository: Repository,
    pub token: String,
    /// Serialises admin operations that change the repository or the active bundle. An
    /// upload takes it only once its files arrived: a slow upload never holds up an
    /// activation or a rollback.
    pub lock: tokio::sync::Mutex<()>,
    /// Bounds the uploads streaming at once ([`MAX_CONCURRENT_UPLOADS`]).
    pub uploads: tokio::sync::Semaphore,
    pub max_upload_bytes: usize,
}

/// An error answer: `{"error": message}` with a status code.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!("admin API: {}", self.message);
        } else {
            tracing::info!("admin API refused: {}", self.message);
        }
        (self.status, Json(json!({ "error": self.message }))).into_response()
    }
}

impl From<RepositoryError> for ApiError {
    fn from(e: RepositoryError) -> Self {
        let status = match &e {
            RepositoryError::InvalidName(_) => StatusCode::BAD_REQUEST,
            RepositoryError::Exists(_) | RepositoryError::Active(_) => StatusCode::CONFLICT,
            RepositoryError::NotFound(_) | RepositoryError::NoHistory => StatusCode::NOT_FOUND,
            RepositoryError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            RepositoryError::Io { .. } | RepositoryError::State(_) => {
                StatusCode::INTERNAL_SERVER_ERROR
            }
        };
        ApiError::new(status, e.to_string())
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// The router over `state`.
pub fn router(state: Arc<AdminState>) -> Router {
    let upload_limit = state.max_upload_bytes;
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/health/live", get(health_live))
        .route("/v2/health/ready", get(health_ready))
        .route(
            "/v2/repository/index",
            get(repository_index).post(repository_index),
        )
        .route(
            "/v2/repository/models/{name}/versions/{version}",
            get(model_show)
                .post(model_upload)
                .delete(model_delete)
                .layer(DefaultBodyLimit::max(upload_limit)),
        )
        .route(
            "/v2/repository/models/{name}/versions/{version}/activate",
            post(model_activate),
        )
        .route("/v2/repository/rollback", post(repository_rollback))
        .route("/metrics", get(metrics_show))
        .route("/openapi.json", get(openapi_show))
        .with_state(state)
}

fn authorize(state: &AdminState, headers: &HeaderMap) -> ApiResult<()> {
    let presented = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match presented {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing bearer token",
        )),
        Some(t) if constant_time_eq(t.as_bytes(), state.token.as_bytes()) => Ok(()),
        Some(_) => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "wrong bearer token",
        )),
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn busy() -> ApiError {
    ApiError::new(
        StatusCode::CONFLICT,
        "another admin operation is in progress; retry",
    )
}

/// Information about the active bundle.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ActiveInfo {
    pub name: String,
    pub version: String,
}

fn active_info(service: &ServiceShared) -> Option<ActiveInfo> {
    service.active.load().as_ref().map(|a| ActiveInfo {
        name: a.name.clone(),
        version: a.version.clone(),
    })
}

async fn server_metadata(State(state): State<Arc<AdminState>>) -> Json<serde_json::Value> {
    state.service.metrics.admin_requests.inc();
    Json(json!({
        "name": "hcswarm-policy-server",
        "version": env!("CARGO_PKG_VERSION"),
        "observation_layout": hcswarm_core::OBSERVATION_LAYOUT_VERSION,
        "wire_version": hcswarm_core::WIRE_VERSION,
        "active": active_info(&state.service),
    }))
}

async fn health_live() -> Json<serde_json::Value> {
    Json(json!({ "live": true }))
}

/// How long a caught panic of the inference worker keeps the server not ready.
const FAULT_HOLD: std::time::Duration = std::time::Duration::from_secs(10);

async fn health_ready(State(state): State<Arc<AdminState>>) -> Response {
    let fault = state
        .service
        .fault
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .clone()
        .filter(|(at, _)| at.elapsed() < FAULT_HOLD);
    if let Some((at, what)) = fault {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({
                "ready": false,
                "error": format!(
                    "the inference worker panicked {:.1} s ago ({what}); it carries on, ready again {} s after the last panic",
                    at.elapsed().as_secs_f32(),
                    FAULT_HOLD.as_secs()
                ),
                "worker_panics": state.service.metrics.worker_panics.get(),
            })),
        )
            .into_response();
    }
    match active_info(&state.service) {
        Some(active) => Json(json!({ "ready": true, "active": active })).into_response(),
        None => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({ "ready": false, "error": "no active bundle" })),
        )
            .into_response(),
    }
}

async fn repository_index(
    State(state): State<Arc<AdminState>>,
) -> ApiResult<Json<serde_json::Value>> {
    state.service.metrics.admin_requests.inc();
    let active = active_info(&state.service).map(|a| BundleId {
        name: a.name,
        version: a.version,
    });
    let entries = state.repository.index(active.as_ref())?;
    Ok(Json(json!(entries)))
}

async fn model_show(
    State(state): State<Arc<AdminState>>,
    Path((name, version)): Path<(String, String)>,
) -> ApiResult<Json<serde_json::Value>> {
    let id = Repository::id(&name, &version)?;
    Ok(Json(json!(state.repository.manifest(&id)?)))
}

#[derive(Deserialize)]
struct UploadQuery {
    #[serde(default)]
    activate: bool,
}

async fn model_upload(
    State(state): State<Arc<AdminState>>,
    Path((name, version)): Path<(String, String)>,
    Query(query): Query<UploadQuery>,
    headers: HeaderMap,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> ApiResult<(StatusCode, Json<serde_json::Value>)> {
    state.service.metrics.admin_requests.inc();
    if let Err(e) = authorize(&state, &headers) {
        // Read the body (bounded by the upload limit) before answering, so the client sees
        // the 401 rather than a connection closed in the middle of its upload.
        if let Ok(mut multipart) = multipart {
            while let Ok(Some(field)) = multipart.next_field().await {
                let _ = field.bytes().await;
            }
        }
        state.service.metrics.refusals.inc();
        return Err(e);
    }
    let _permit = state.uploads.acquire().await.map_err(|_| busy())?;
    let result = upload(&state, &name, &version, query.activate, multipart).await;
    if result.is_err() {
        state.service.metrics.refusals.inc();
    }
    result
}

async fn upload(
    state: &Arc<AdminState>,
    name: &str,
    version: &str,
    activate_after: bool,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> ApiResult<(StatusCode, Json<serde_json::Value>)> {
    let id = Repository::id(name, version)?;
    if state.repository.contains(&id) {
        return Err(RepositoryError::Exists(id).into());
    }
    let mut multipart = multipart.map_err(|e| {
        ApiError::new(
            e.status(),
            format!("upload must be multipart/form-data: {e}"),
        )
    })?;
    let staging = state.repository.staging_dir()?;
    let cleanup = StagingGuard(staging.clone());
    tokio::time::timeout(UPLOAD_TIMEOUT, receive(state, &mut multipart, &staging))
        .await
        .map_err(|_| {
            ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                format!(
                    "the upload did not arrive within {} s",
                    UPLOAD_TIMEOUT.as_secs()
                ),
            )
        })??;
    // Only now, with every file on disk, the repository and the active bundle are touched.
    let _guard = state.lock.lock().await;
    if state.repository.contains(&id) {
        return Err(RepositoryError::Exists(id).into());
    }
    install(state, &id, staging, cleanup, activate_after).await
}

/// Streams an upload's files into `staging`.
async fn receive(
    state: &Arc<AdminState>,
    multipart: &mut Multipart,
    staging: &std::path::Path,
) -> ApiResult<()> {
    let mut count = 0;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(multipart_error(e, state.max_upload_bytes)),
        };
        let file = field.name().unwrap_or_default().to_owned();
        hcswarm_core::check_chunk("uploaded file name", &file)
            .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, e.to_string()))?;
        count += 1;
        if count > MAX_UPLOAD_FILES {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("an upload holds at most {MAX_UPLOAD_FILES} files"),
            ));
        }
        let bytes = field
            .bytes()
            .await
            .map_err(|e| multipart_error(e, state.max_upload_bytes))?;
        let path = staging.join(&file);
        tokio::fs::write(&path, &bytes).await.map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("writing {file}: {e}"),
            )
        })?;
    }
    Ok(())
}

/// Validates a received upload and moves it into the repository (the caller holds the
/// admin lock), then activates it when asked.
async fn install(
    state: &Arc<AdminState>,
    id: &BundleId,
    staging: std::path::PathBuf,
    cleanup: StagingGuard,
    activate_after: bool,
) -> ApiResult<(StatusCode, Json<serde_json::Value>)> {
    if !staging.join("manifest.json").is_file() {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "the upload has no manifest.json",
        ));
    }
    let staged = staging.clone();
    let (bundle, _engine) = validate_off_executor(state, staged).await?;
    if bundle.manifest.name != id.name || bundle.manifest.version != id.version {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "the manifest names {}/{} but the upload is for {id}",
                bundle.manifest.name, bundle.manifest.version
            ),
        ));
    }
    // Files the manifest does not list do not enter the repository.
    for entry in std::fs::read_dir(&staging)
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
    {
        let entry =
            entry.map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        let file = entry.file_name().to_string_lossy().into_owned();
        if file != "manifest.json" && !bundle.manifest.files.contains_key(&file) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    state.repository.commit(&staging, id)?;
    cleanup.disarm();
    tracing::info!("stored bundle {id}");
    let mut body = json!({ "name": id.name, "version": id.version, "stored": true });
    if activate_after {
        let info = activate(state, id).await?;
        body["active"] = json!(info);
    }
    Ok((StatusCode::CREATED, Json(body)))
}

fn multipart_error(e: axum::extract::multipart::MultipartError, limit: usize) -> ApiError {
    let status = e.status();
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(status, format!("upload exceeds the limit of {limit} bytes"))
    } else {
        ApiError::new(status, format!("malformed upload: {e}"))
    }
}

/// Verifies a bundle directory fully: manifest, checksums, ONNX, contract, trial inference.
pub fn validate_dir(
    dir: &std::path::Path,
    recorded: Option<&[f32]>,
) -> ApiResult<(BundleFiles, Engine)> {
    let bundle = read_bundle(dir).map_err(|e| {
        let status = match e {
            hcswarm_bundle::BundleError::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
            hcswarm_bundle::BundleError::MissingFile(_)
            | hcswarm_bundle::BundleError::Checksum { .. } => StatusCode::BAD_REQUEST,
            _ => StatusCode::UNPROCESSABLE_ENTITY,
        };
        ApiError::new(status, format!("invalid bundle: {e}"))
    })?;
    let engine = Engine::load(&bundle, recorded).map_err(|e| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("invalid bundle: {e}"),
        )
    })?;
    Ok((bundle, engine))
}

/// [`validate_dir`] on the blocking pool, with the latest observation for the trial.
async fn validate_off_executor(
    state: &AdminState,
    dir: std::path::PathBuf,
) -> ApiResult<(BundleFiles, Engine)> {
    let recorded = state
        .service
        .last_observation
        .lock()
        .expect("not poisoned")
        .clone();
    tokio::task::spawn_blocking(move || validate_dir(&dir, recorded.as_deref()))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

/// Removes a staging directory unless disarmed.
struct StagingGuard(std::path::PathBuf);

impl StagingGuard {
    fn disarm(self) {
        std::mem::forget(self);
    }
}

impl Drop for StagingGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Loads `id`, swaps it in and records the choice. The caller holds the admin lock.
pub async fn activate(state: &Arc<AdminState>, id: &BundleId) -> ApiResult<ActiveInfo> {
    let dir = state.repository.bundle_dir(id);
    if !state.repository.contains(id) {
        return Err(RepositoryError::NotFound(id.clone()).into());
    }
    let (bundle, engine) = validate_off_executor(state, dir).await?;
    let mut repo_state = state.repository.state()?;
    if repo_state.active.as_ref() != Some(id) {
        if let Some(previous) = repo_state.active.take() {
            repo_state.history.push(previous);
        }
        repo_state.active = Some(id.clone());
    }
    swap_in(state, &repo_state, bundle, engine)
}

fn swap_in(
    state: &AdminState,
    repo_state: &RepositoryState,
    bundle: BundleFiles,
    engine: Engine,
) -> ApiResult<ActiveInfo> {
    // Persist first: if that fails, nothing changed.
    state.repository.save_state(repo_state)?;
    let info = ActiveInfo {
        name: bundle.manifest.name.clone(),
        version: bundle.manifest.version.clone(),
    };
    state.service.active.store(Some(Arc::new(ActiveBundle {
        engine,
        name: info.name.clone(),
        version: info.version.clone(),
    })));
    state.service.metrics.swaps.inc();
    tracing::info!("active bundle is now {}/{}", info.name, info.version);
    Ok(info)
}

async fn model_activate(
    State(state): State<Arc<AdminState>>,
    Path((name, version)): Path<(String, String)>,
    headers: HeaderMap,
) -> ApiResult<Json<serde_json::Value>> {
    state.service.metrics.admin_requests.inc();
    authorize(&state, &headers)?;
    let _guard = state.lock.try_lock().map_err(|_| busy())?;
    let id = Repository::id(&name, &version)?;
    match activate(&state, &id).await {
        Ok(info) => Ok(Json(json!({ "active": info }))),
        Err(e) => {
            state.service.metrics.refusals.inc();
            Err(e)
        }
    }
}

async fn repository_rollback(
    State(state): State<Arc<AdminState>>,
    headers: HeaderMap,
) -> ApiResult<Json<serde_json::Value>> {
    state.service.metrics.admin_requests.inc();
    authorize(&state, &headers)?;
    let _guard = state.lock.try_lock().map_err(|_| busy())?;
    let mut repo_state = state.repository.state()?;
    let previous = repo_state.history.pop().ok_or(RepositoryError::NoHistory)?;
    let dir = state.repository.bundle_dir(&previous);
    let (bundle, engine) = validate_off_executor(&state, dir).await?;
    repo_state.active = Some(previous);
    let info = swap_in(&state, &repo_state, bundle, engine)?;
    Ok(Json(json!({ "active": info })))
}

async fn model_delete(
    State(state): State<Arc<AdminState>>,
    Path((name, version)): Path<(String, String)>,
    headers: HeaderMap,
) -> ApiResult<StatusCode> {
    state.service.metrics.admin_requests.inc();
    authorize(&state, &headers)?;
    let _guard = state.lock.try_lock().map_err(|_| busy())?;
    let id = Repository::id(&name, &version)?;
    let mut repo_state = state.repository.state()?;
    if repo_state.active.as_ref() == Some(&id) {
        return Err(RepositoryError::Active(id).into());
    }
    state.repository.delete(&id)?;
    let before = repo_state.history.len();
    repo_state.history.retain(|h| h != &id);
    if repo_state.history.len() != before {
        state.repository.save_state(&repo_state)?;
    }
    Ok(StatusCode::NO_CONTENT)
}

async fn metrics_show(State(state): State<Arc<AdminState>>) -> impl IntoResponse {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        state.service.metrics.render(),
    )
}

async fn openapi_show() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI)
}
