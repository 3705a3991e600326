//! The view's HTTP side: the page, its state and events, and the admin proxy's routes
//! ([`router`], testable without a socket).

use crate::AdminLink;
use crate::FRAME_PERIOD;
use crate::live::{Live, Snapshot};
use crate::proxy::{model_activate, model_rollback, models_show};
use axum::extract::State;
use axum::http::header;
use axum::response::Html;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::routing::{get, post};
use axum::{Json, Router};
use std::convert::Infallible;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

const INDEX_HTML: &str = include_str!("../static/index.html");
const VIEW_JS: &str = include_str!("../static/view.js");

/// What the routes share: the live picture and the admin link.
pub(crate) struct Shared {
    pub(crate) swarm: String,
    pub(crate) live: Mutex<Live>,
    pub(crate) admin: Option<AdminLink>,
    pub(crate) http: reqwest::Client,
}

impl Shared {
    pub(crate) fn snapshot(&self) -> Snapshot {
        self.live
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .snapshot(&self.swarm, self.admin.is_some(), Instant::now())
    }
}

/// The live picture, usable even if a callback panicked while holding it.
pub(crate) fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, Live> {
    shared.live.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The view's routes over `shared`; `stopped` ends every event stream.
pub(crate) fn router(shared: Arc<Shared>, stopped: tokio::sync::watch::Receiver<bool>) -> Router {
    Router::new()
        .route("/", get(|| async { Html(INDEX_HTML) }))
        .route(
            "/view.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    VIEW_JS,
                )
            }),
        )
        .route("/api/state", get(state_show))
        .route(
            "/events",
            get(move |State(shared): State<Arc<Shared>>| events(shared, stopped.clone())),
        )
        .route("/api/models", get(models_show))
        .route("/api/activate", post(model_activate))
        .route("/api/rollback", post(model_rollback))
        .with_state(shared)
}

async fn state_show(State(shared): State<Arc<Shared>>) -> Json<Snapshot> {
    Json(shared.snapshot())
}

async fn events(
    shared: Arc<Shared>,
    stopped: tokio::sync::watch::Receiver<bool>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    let mut interval = tokio::time::interval(FRAME_PERIOD);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let stream = futures_util::stream::unfold(
        (shared, interval, stopped),
        |(shared, mut interval, mut stopped)| async move {
            tokio::select! {
                _ = interval.tick() => {}
                _ = stopped.wait_for(|s| *s) => return None,
            }
            let json = serde_json::to_string(&shared.snapshot()).unwrap_or_default();
            Some((Ok(Event::default().data(json)), (shared, interval, stopped)))
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::{Request, StatusCode};
    use http_body_util::BodyExt;
    use tower::ServiceExt;

    fn app(admin: Option<AdminLink>) -> Router {
        let shared = Arc::new(Shared {
            swarm: "lab".into(),
            live: Mutex::new(Live::new(None)),
            admin,
            http: reqwest::Client::new(),
        });
        let (_stop, stopped) = tokio::sync::watch::channel(false);
        router(shared, stopped)
    }

    async fn call(app: Router, request: Request<Body>) -> (StatusCode, String) {
        let response = app.oneshot(request).await.unwrap();
        let status = response.status();
        let body = response.into_body().collect().await.unwrap().to_bytes();
        (status, String::from_utf8_lossy(&body).into_owned())
    }

    fn get(path: &str) -> Request<Body> {
        Request::get(path).body(Body::empty()).unwrap()
    }

    #[tokio::test]
    async fn the_page_its_script_and_its_state_are_served() {
        let (status, page) = call(app(None), get("/")).await;
        assert_eq!(status, StatusCode::OK);
        assert!(page.contains("view.js"), "{page}");
        let response = app(None).oneshot(get("/view.js")).await.unwrap();
        assert_eq!(
            response.headers()[header::CONTENT_TYPE],
            "text/javascript; charset=utf-8"
        );
        let (status, state) = call(app(None), get("/api/state")).await;
        assert_eq!(status, StatusCode::OK);
        let state: serde_json::Value = serde_json::from_str(&state).unwrap();
        assert_eq!(state["swarm"], "lab");
    }

    #[tokio::test]
    async fn model_control_needs_the_pages_header_and_a_policy_server() {
        let post = |header: bool| {
            let mut request = Request::post("/api/rollback");
            if header {
                request = request.header("x-hcswarm-view", "1");
            }
            request.body(Body::empty()).unwrap()
        };
        // Another origin's page cannot send the header: refused before anything is asked.
        let link = AdminLink {
            url: "http://127.0.0.1:9".into(),
            token: Some("secret".into()),
        };
        let (status, body) = call(app(Some(link)), post(false)).await;
        assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
        assert!(!body.contains("secret"), "{body}");
        // Without an admin link the view says so.
        let (status, body) = call(app(None), post(true)).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
        let (status, _) = call(app(None), get("/api/models")).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
    }

    #[tokio::test]
    async fn an_activation_with_a_bad_name_is_refused_here() {
        let link = AdminLink {
            url: "http://127.0.0.1:9".into(),
            token: Some("secret".into()),
        };
        let request = Request::post("/api/activate")
            .header("x-hcswarm-view", "1")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(r#"{"name": "../etc", "version": "1"}"#))
            .unwrap();
        let (status, body) = call(app(Some(link)), request).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    }
}
