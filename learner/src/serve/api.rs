//! The HTTP routes. Every error is a JSON object `{"error": "..."}` with a 4xx status that says
//! what was wrong; handlers never panic on input.

use super::App;
use super::events;
use super::manager::ManageError;
use super::request::{self, StartRequest};
use axum::Router;
use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, Method, StatusCode, Uri, header};
use axum::response::sse::{KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};
use std::sync::Arc;
use std::time::Duration;

/// The web page, embedded so the binary serves it without any file or network access.
const PAGE: &str = include_str!("../../web/index.html");

pub struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, axum::Json(json!({"error": self.1}))).into_response()
    }
}

impl From<ManageError> for ApiError {
    fn from(e: ManageError) -> Self {
        let status = match &e {
            ManageError::NotFound(_) => StatusCode::NOT_FOUND,
            ManageError::Conflict(_) => StatusCode::CONFLICT,
            ManageError::Invalid(_) => StatusCode::BAD_REQUEST,
            // Disk full, permissions: the service's problem, but say exactly which file.
            ManageError::Io(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError(status, e.to_string())
    }
}

impl From<request::BadRequest> for ApiError {
    fn from(e: request::BadRequest) -> Self {
        ApiError(StatusCode::BAD_REQUEST, e.0)
    }
}

type ApiResult = Result<Response, ApiError>;

pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/index.html", get(page))
        .route("/api/runs", get(list_runs).post(start_run))
        .route("/api/runs/{id}", get(run_status))
        .route("/api/runs/{id}/stop", post(stop_run))
        .route("/api/runs/{id}/resume", post(resume_run))
        .route("/api/runs/{id}/episodes", get(run_episodes))
        .route("/api/runs/{id}/events", get(run_events))
        .route("/api/events", get(all_events))
        .route("/api/tasks", get(tasks))
        .route("/api/controller", get(controller))
        .route("/metrics", get(metrics))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(app)
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn not_found(method: Method, uri: Uri) -> ApiError {
    ApiError(
        StatusCode::NOT_FOUND,
        format!("no route {method} {}", uri.path()),
    )
}

async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{method} is not allowed on {}", uri.path()),
    )
}

fn known(app: &App, id: &str) -> Result<(), ApiError> {
    if app.manager.with_runs(|runs| runs.contains_key(id)) {
        Ok(())
    } else {
        Err(ApiError(StatusCode::NOT_FOUND, format!("no run `{id}`")))
    }
}

async fn list_runs(State(app): State<Arc<App>>) -> Response {
    let mut runs: Vec<Value> = app
        .manager
        .with_runs(|runs| runs.values().map(|r| r.status()).collect());
    runs.sort_by(|a, b| {
        let t = |v: &Value| v["created"].as_f64().unwrap_or(0.0);
        t(a).total_cmp(&t(b))
            .then_with(|| a["id"].as_str().cmp(&b["id"].as_str()))
    });
    axum::Json(json!({"runs": runs})).into_response()
}

async fn start_run(State(app): State<Arc<App>>, body: Bytes) -> ApiResult {
    let status = match request::parse_start(&body, &app.base)? {
        StartRequest::Train(t) => app.manager.start_train(*t)?,
        StartRequest::Eval(e) => app.manager.start_eval(e)?,
    };
    let location = format!("/api/runs/{}", status["id"].as_str().unwrap_or(""));
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        axum::Json(status),
    )
        .into_response())
}

async fn run_status(State(app): State<Arc<App>>, Path(id): Path<String>) -> ApiResult {
    app.manager
        .with_runs(|runs| runs.get(&id).map(|r| r.status()))
        .map(|s| axum::Json(s).into_response())
        .ok_or_else(|| ApiError(StatusCode::NOT_FOUND, format!("no run `{id}`")))
}

async fn stop_run(State(app): State<Arc<App>>, Path(id): Path<String>) -> ApiResult {
    let status = app.manager.stop(&id)?;
    Ok((StatusCode::ACCEPTED, axum::Json(status)).into_response())
}

async fn resume_run(State(app): State<Arc<App>>, Path(id): Path<String>, body: Bytes) -> ApiResult {
    known(&app, &id)?;
    let req = request::parse_resume(&body)?;
    let status = app.manager.resume(&id, req.steps)?;
    Ok((StatusCode::ACCEPTED, axum::Json(status)).into_response())
}

#[derive(serde::Deserialize)]
struct After {
    after: Option<u64>,
}

fn query_after(
    q: Result<Query<After>, axum::extract::rejection::QueryRejection>,
) -> Result<Option<u64>, ApiError> {
    match q {
        Ok(Query(a)) => Ok(a.after),
        Err(e) => Err(ApiError(
            StatusCode::BAD_REQUEST,
            format!("query: {}", e.body_text()),
        )),
    }
}

async fn run_episodes(
    State(app): State<Arc<App>>,
    Path(id): Path<String>,
    q: Result<Query<After>, axum::extract::rejection::QueryRejection>,
) -> ApiResult {
    let after = query_after(q)?.unwrap_or(0);
    app.manager
        .with_runs(|runs| {
            runs.get(&id).map(|r| {
                let rows: Vec<_> = r.rows.iter().filter(|row| row.episode > after).collect();
                axum::Json(json!({"id": id, "episodes": rows})).into_response()
            })
        })
        .ok_or_else(|| ApiError(StatusCode::NOT_FOUND, format!("no run `{id}`")))
}

fn last_event_id(headers: &HeaderMap) -> Result<Option<u64>, ApiError> {
    match headers.get("last-event-id") {
        None => Ok(None),
        Some(v) => v
            .to_str()
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .map(Some)
            .ok_or_else(|| {
                ApiError(
                    StatusCode::BAD_REQUEST,
                    "header `Last-Event-ID`: expected an event id this service sent (an integer)"
                        .into(),
                )
            }),
    }
}

fn keep_alive() -> KeepAlive {
    KeepAlive::new().interval(Duration::from_secs(15))
}

async fn run_events(
    State(app): State<Arc<App>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    q: Result<Query<After>, axum::extract::rejection::QueryRejection>,
) -> ApiResult {
    let after = last_event_id(&headers)?.or(query_after(q)?).unwrap_or(0);
    let stream = events::run_stream(&app.manager, &id, after, app.shutdown.clone())
        .ok_or_else(|| ApiError(StatusCode::NOT_FOUND, format!("no run `{id}`")))?;
    Ok(Sse::new(stream).keep_alive(keep_alive()).into_response())
}

async fn all_events(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let last = last_event_id(&headers)?;
    let stream = events::all_stream(&app.manager, last, app.shutdown.clone());
    Ok(Sse::new(stream).keep_alive(keep_alive()).into_response())
}

async fn tasks() -> Response {
    let methods: Vec<&str> = shared::config::Method::ALL
        .iter()
        .map(|m| m.name())
        .collect();
    axum::Json(json!({"tasks": sim::task_names(), "methods": methods})).into_response()
}

async fn controller(State(app): State<Arc<App>>) -> Response {
    let timeout = Duration::from_millis(app.manager.cfg.controller_timeout_ms);
    let v = super::controller::status(&app.manager.cfg.instance, timeout, &app.probe).await;
    axum::Json(v).into_response()
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    let text = app.manager.with_runs(super::metrics::render);
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response()
}
