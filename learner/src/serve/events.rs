//! Server-Sent Events: `GET /api/runs/{id}/events` (one run, replayed from its first episode
//! or after `Last-Event-ID` / `?after=`, ids = episode numbers) and `GET /api/events` (every
//! run, live, ids = the service's event sequence numbers, resumable from `Last-Event-ID` while
//! the last 4096 events are kept).
//!
//! Event types: `episode` (a row of `episodes.csv` plus `run`), `status` (the run's status
//! JSON), `reset` (the run's episode log was rewritten: fetch it again), `resync` (events were
//! lost: fetch everything again), `hello` (first event of `/api/events`, carries the id to
//! resume from).

use super::manager::{Event, EventKind, Manager};
use axum::response::sse::Event as SseEvent;
use futures_util::Stream;
use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;

/// Browsers reconnect this soon after a stream ends.
const RETRY: Duration = Duration::from_secs(1);

struct Feed {
    pending: VecDeque<SseEvent>,
    rx: broadcast::Receiver<Event>,
    /// `Some(run)`: the per-run stream, with episode numbers as ids.
    run: Option<String>,
    last_episode: u64,
    deadline: Option<Instant>,
    shutdown: watch::Receiver<bool>,
}

fn sse(kind: &str, data: &serde_json::Value) -> SseEvent {
    SseEvent::default().event(kind).data(data.to_string())
}

impl Feed {
    /// The next event to send, or None when the stream ends.
    async fn next(&mut self) -> Option<SseEvent> {
        loop {
            if let Some(e) = self.pending.pop_front() {
                return Some(e);
            }
            if *self.shutdown.borrow() {
                return None;
            }
            let deadline = self.deadline;
            let ended = async move {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            let received = tokio::select! {
                r = self.rx.recv() => r,
                _ = ended => return None,
                _ = self.shutdown.changed() => return None,
            };
            match received {
                Ok(event) => {
                    if let Some(e) = self.convert(event) {
                        return Some(e);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    return Some(sse("resync", &serde_json::json!({"lost": n})));
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    fn convert(&mut self, event: Event) -> Option<SseEvent> {
        match &self.run {
            None => Some(sse(event.kind.name(), &event.data).id(event.seq.to_string())),
            Some(run) if *run != event.run => None,
            Some(_) => match event.kind {
                EventKind::Episode => {
                    let episode = event.episode.unwrap_or(0);
                    // Already sent in the replay.
                    if episode <= self.last_episode {
                        return None;
                    }
                    self.last_episode = episode;
                    Some(sse("episode", &event.data).id(episode.to_string()))
                }
                EventKind::Reset => {
                    let kept = event.data["episodes"].as_u64().unwrap_or(0);
                    self.last_episode = self.last_episode.min(kept);
                    Some(sse("reset", &event.data).id(self.last_episode.to_string()))
                }
                EventKind::Status => Some(sse("status", &event.data)),
            },
        }
    }
}

fn stream_of(feed: Feed) -> impl Stream<Item = Result<SseEvent, Infallible>> {
    futures_util::stream::unfold(feed, |mut feed| async move {
        feed.next().await.map(|e| (Ok(e), feed))
    })
}

fn deadline(max_s: u64) -> Option<Instant> {
    (max_s > 0).then(|| Instant::now() + Duration::from_secs(max_s))
}

/// One run's episodes after `after`, then its live events; None if the run is unknown.
pub fn run_stream(
    manager: &Arc<Manager>,
    id: &str,
    after: u64,
    shutdown: watch::Receiver<bool>,
) -> Option<impl Stream<Item = Result<SseEvent, Infallible>> + use<>> {
    let sub = manager.subscribe(None, |runs| {
        runs.get(id).map(|r| {
            let rows: Vec<_> = r
                .rows
                .iter()
                .filter(|row| row.episode > after)
                .cloned()
                .collect();
            (r.status(), rows)
        })
    });
    let (status, rows) = sub.view?;
    let rx = sub.rx;
    let mut pending = VecDeque::new();
    let mut last_episode = after;
    pending.push_back(sse("status", &status).retry(RETRY).id(after.to_string()));
    for row in rows {
        let mut data = serde_json::to_value(&row).unwrap_or_default();
        data["run"] = serde_json::json!(id);
        last_episode = row.episode;
        pending.push_back(sse("episode", &data).id(row.episode.to_string()));
    }
    Some(stream_of(Feed {
        pending,
        rx,
        run: Some(id.to_owned()),
        last_episode,
        deadline: deadline(manager.cfg.sse_max_stream_s),
        shutdown,
    }))
}

/// Every run's events; with `last_seen` the ones missed since.
pub fn all_stream(
    manager: &Arc<Manager>,
    last_seen: Option<u64>,
    shutdown: watch::Receiver<bool>,
) -> impl Stream<Item = Result<SseEvent, Infallible>> + use<> {
    let sub = manager.subscribe(last_seen, |_| ());
    let mut pending = VecDeque::new();
    let mut replay = Vec::new();
    match (last_seen, sub.missed) {
        (Some(_), Some(events)) => replay = events,
        (Some(_), None) => pending.push_back(sse("resync", &serde_json::json!({"lost": null}))),
        (None, _) => {}
    }
    // Where a client cut off right after `hello` resumes: before the replay, if there is one.
    let newest = match (last_seen, replay.is_empty()) {
        (Some(seen), false) => seen,
        _ => sub.newest,
    };
    let rx = sub.rx;
    pending.push_front(
        sse("hello", &serde_json::json!({"seq": newest}))
            .retry(RETRY)
            .id(newest.to_string()),
    );
    for e in replay {
        pending.push_back(sse(e.kind.name(), &e.data).id(e.seq.to_string()));
    }
    stream_of(Feed {
        pending,
        rx,
        run: None,
        last_episode: 0,
        deadline: deadline(manager.cfg.sse_max_stream_s),
        shutdown,
    })
}
