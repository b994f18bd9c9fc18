//! The pilot's web page, served by the runtime (and by a replay): one page (`web/`) with the
//! overhead map under Leaflet, fed by server-sent events of the core's snapshots, and the JSON
//! BlueOS's service scanner asks for. Read-only but for one request that changes the state, a
//! security boundary: `POST /localisation/start` (the pilot's coarse start) needs
//! `Authorization: Bearer <[http] control_token>`. Without a configured token, or with a wrong
//! one, it is refused and logged; an accepted one reaches the core as a recorded record, so that
//! a replay follows it as the dive did.
//!
//! Routes: `/` and its files; `/state` (the latest snapshot); `/events` (every snapshot, as
//! SSE `view` events); `/map.json` and `/map/tiles/{z}/{x}/{y}` (the overhead map);
//! `/register_service` (BlueOS); `POST /localisation/start`.

use super::io::Input;
use super::view::LiveView;
use crate::clock::MonotonicClock;
use crate::overhead::tiles::{MAX_ZOOM, MIN_ZOOM, MapTiles, TILE_PX};
use crate::record::Stream;
use crate::slam::localise::CoarseStart;
use axum::Router;
use axum::body::Bytes;
use axum::extract::{Path as UrlPath, State};
use axum::http::HeaderMap;
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Json, Response};
use axum::routing::{get, post};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::watch;

#[derive(Debug, Error)]
pub enum WebError {
    #[error("the web view cannot listen on {addr}: {source}")]
    Bind { addr: String, source: std::io::Error },
}

/// `[http]` of the companion configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpConfig {
    pub enabled: bool,
    pub listen: String,
    /// The page's files; found beside the binary or in the source tree when unset.
    pub web_root: Option<String>,
    /// What a request that changes the state must carry (`Authorization: Bearer ...`); none:
    /// the page is read-only. A secret: never written out with the effective configuration.
    #[serde(skip_serializing)]
    pub control_token: Option<String>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self { enabled: true, listen: "0.0.0.0:8095".into(), web_root: None, control_token: None }
    }
}

/// Where an accepted request goes: the core's input, on the runtime's clock, behind the token.
#[derive(Clone)]
pub struct Control {
    pub token: String,
    pub to_core: tokio::sync::mpsc::Sender<Input>,
    pub clock: MonotonicClock,
}

/// Snapshots go out at most this often.
pub const VIEW_INTERVAL_S: f64 = 0.5;

/// Files the page is made of, by URL, relative to the web root. Leaflet comes from npm
/// (`web/package.json`, installed by `.ci/setup`).
const FILES: [(&str, &str, &str); 5] = [
    ("/", "index.html", "text/html; charset=utf-8"),
    ("/app.js", "app.js", "text/javascript"),
    ("/style.css", "style.css", "text/css"),
    ("/leaflet/leaflet.js", "node_modules/leaflet/dist/leaflet.js", "text/javascript"),
    ("/leaflet/leaflet.css", "node_modules/leaflet/dist/leaflet.css", "text/css"),
];

/// Where the page's files are: the configured root, `../share/oislam/web` beside the binary
/// (the extension's image), or this source tree's `web/`.
pub fn web_root(configured: Option<&str>) -> Option<PathBuf> {
    let beside = std::env::current_exe().ok().and_then(|e| Some(e.parent()?.join("../share/oislam/web")));
    let candidates =
        [configured.map(PathBuf::from), beside, Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/web")))];
    candidates.into_iter().flatten().find(|p| p.join("index.html").is_file())
}

#[derive(Clone)]
struct Served {
    views: watch::Receiver<Arc<LiveView>>,
    tiles: Option<Arc<MapTiles>>,
    root: Option<PathBuf>,
    control: Option<Control>,
}

pub async fn bind(addr: &str) -> Result<tokio::net::TcpListener, WebError> {
    tokio::net::TcpListener::bind(addr).await.map_err(|source| WebError::Bind { addr: addr.into(), source })
}

/// Serves until `shutdown` resolves; `control` None refuses every request that changes the state
/// (no token configured, or a replay).
pub async fn serve(
    listener: tokio::net::TcpListener,
    views: watch::Receiver<Arc<LiveView>>,
    tiles: Option<Arc<MapTiles>>,
    root: Option<PathBuf>,
    control: Option<Control>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let mut app = Router::new()
        .route("/localisation/start", post(coarse_start))
        .route("/state", get(state))
        .route("/events", get(events))
        .route("/map.json", get(map_json))
        .route("/map/tiles/{z}/{x}/{y}", get(tile))
        .route("/register_service", get(register_service));
    for (url, _, _) in FILES {
        app = app.route(url, get(move |s: State<Served>| file(s, url)));
    }
    let app = app.with_state(Served { views, tiles, root, control });
    axum::serve(listener, app).with_graceful_shutdown(shutdown).await
}

async fn file(State(s): State<Served>, url: &'static str) -> Response {
    let Some((_, rel, mime)) = FILES.iter().find(|f| f.0 == url) else { return StatusCode::NOT_FOUND.into_response() };
    let Some(root) = &s.root else {
        return (StatusCode::NOT_FOUND, "the page's files are not installed (web/); /state and /events still answer")
            .into_response();
    };
    match tokio::fs::read(root.join(rel)).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, *mime), (header::CACHE_CONTROL, "no-cache")], bytes).into_response(),
        Err(e) => (StatusCode::NOT_FOUND, format!("{}: {e}", Path::new(rel).display())).into_response(),
    }
}

/// The pilot's coarse start (`CoarseStart` as JSON), behind the token.
async fn coarse_start(State(s): State<Served>, headers: HeaderMap, body: Bytes) -> Response {
    let Some(control) = &s.control else {
        tracing::warn!("refused a coarse start: the page is read-only (no [http] control_token configured)");
        return (StatusCode::FORBIDDEN, "the page is read-only: no [http] control_token is configured\n")
            .into_response();
    };
    let given =
        headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
    if !given.is_some_and(|g| same_secret(g.as_bytes(), control.token.as_bytes())) {
        tracing::warn!("refused a coarse start: {} token", if given.is_some() { "a wrong" } else { "no" });
        return (StatusCode::UNAUTHORIZED, "a request that changes the state needs the control token\n")
            .into_response();
    }
    if let Err(why) = CoarseStart::decode(&body) {
        return (StatusCode::BAD_REQUEST, format!("{why}\n")).into_response();
    }
    let record = Input::Record { stream: Stream::PilotRequest, t_ns: control.clock.now_ns(), bytes: body.to_vec() };
    match control.to_core.send(record).await {
        Ok(()) => {
            tracing::info!("coarse start accepted: {}", String::from_utf8_lossy(&body));
            (StatusCode::ACCEPTED, "localising within the coarse start\n").into_response()
        }
        Err(_) => (StatusCode::SERVICE_UNAVAILABLE, "the companion is stopping\n").into_response(),
    }
}

/// Compares in time independent of where they differ (a token is not guessed byte by byte).
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn state(State(s): State<Served>) -> Json<LiveView> {
    Json(LiveView::clone(&s.views.borrow()))
}

async fn events(State(s): State<Served>) -> impl IntoResponse {
    let stream = futures_util::stream::unfold((s.views, true), |(mut views, first)| async move {
        if !first {
            views.changed().await.ok()?;
        }
        let view = Arc::clone(&views.borrow_and_update());
        let event = Event::default().event("view").json_data(&*view).map_err(std::io::Error::other);
        Some((event, (views, false)))
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
}

#[derive(Serialize)]
struct MapInfo {
    /// South-west and north-east (north, east) of the map in the map frame; none without a map.
    bounds: Option<[[f64; 2]; 2]>,
    photo: bool,
    min_zoom: i32,
    max_zoom: i32,
}

async fn map_json(State(s): State<Served>) -> Json<MapInfo> {
    Json(MapInfo {
        bounds: s.tiles.as_ref().map(|t| t.bounds()),
        photo: s.tiles.as_ref().is_some_and(|t| t.has_photo()),
        min_zoom: MIN_ZOOM,
        max_zoom: MAX_ZOOM,
    })
}

async fn tile(State(s): State<Served>, UrlPath((z, x, y)): UrlPath<(i32, i64, i64)>) -> Response {
    let Some(tiles) = s.tiles else { return StatusCode::NOT_FOUND.into_response() };
    let png = tokio::task::spawn_blocking(move || {
        // Beside the map a clear tile, so that the page logs no missing ones.
        let img = tiles
            .tile(z, x, y)
            .or_else(|| (MIN_ZOOM..=MAX_ZOOM).contains(&z).then(|| image::RgbaImage::new(TILE_PX, TILE_PX)))?;
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).ok()?;
        Some(out.into_inner())
    })
    .await
    .ok()
    .flatten();
    match png {
        Some(bytes) => {
            ([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "max-age=3600")], bytes).into_response()
        }
        None => StatusCode::NOT_FOUND.into_response(),
    }
}

/// What BlueOS's helper reads to list the extension in its menu.
#[derive(Serialize)]
struct ServiceMetadata {
    name: &'static str,
    description: &'static str,
    icon: &'static str,
    company: &'static str,
    version: &'static str,
    webpage: &'static str,
    api: &'static str,
    new_page: bool,
    works_in_relative_paths: bool,
}

async fn register_service() -> Json<ServiceMetadata> {
    Json(ServiceMetadata {
        name: "oislam",
        description: "Overhead-image-aided sonar SLAM: position for ArduSub without GPS, and the live map",
        icon: "mdi-map-marker-path",
        company: "oislam",
        version: env!("CARGO_PKG_VERSION"),
        // The page itself: the extension has no web site of its own.
        webpage: "/",
        api: "/state",
        new_page: false,
        works_in_relative_paths: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// One POST of `body` with `auth` (an Authorization header's value): the status code.
    async fn post(addr: std::net::SocketAddr, auth: Option<&str>, body: &str) -> u16 {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let auth = auth.map_or(String::new(), |a| format!("Authorization: {a}\r\n"));
        let request = format!(
            "POST /localisation/start HTTP/1.1\r\nHost: x\r\n{auth}Content-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        s.write_all(request.as_bytes()).await.unwrap();
        let mut raw = String::new();
        s.read_to_string(&mut raw).await.unwrap();
        raw.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
    }

    /// A server on port 0 with `control`; its address.
    async fn server(control: Option<Control>) -> std::net::SocketAddr {
        let listener = bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (_views, view) = watch::channel(Arc::new(LiveView::default()));
        tokio::spawn(async move {
            let _keep = _views;
            serve(listener, view, None, None, control, std::future::pending()).await
        });
        addr
    }

    #[tokio::test]
    async fn a_coarse_start_needs_the_configured_token_and_reaches_the_core_as_a_record() {
        let (to_core, mut from_web) = tokio::sync::mpsc::channel(4);
        let control = Control { token: "harbour-7".into(), to_core, clock: MonotonicClock::start() };
        let addr = server(Some(control)).await;
        let start = r#"{"north_m": 12.5, "east_m": -40.0, "radius_m": 20.0}"#;
        assert_eq!(post(addr, None, start).await, 401, "no token");
        assert_eq!(post(addr, Some("Bearer harbour-8"), start).await, 401, "a wrong token");
        assert_eq!(post(addr, Some("harbour-7"), start).await, 401, "not a bearer token");
        assert!(from_web.try_recv().is_err(), "nothing refused reached the core");
        assert_eq!(post(addr, Some("Bearer harbour-7"), r#"{"north_m": 1}"#).await, 400);
        assert_eq!(post(addr, Some("Bearer harbour-7"), start).await, 202);
        match from_web.recv().await {
            Some(Input::Record { stream: Stream::PilotRequest, bytes, .. }) => {
                assert_eq!(CoarseStart::decode(&bytes).unwrap().radius_m, 20.0)
            }
            _ => panic!("no pilot request reached the core"),
        }
    }

    #[tokio::test]
    async fn without_a_token_configured_the_page_is_read_only() {
        let addr = server(None).await;
        let start = r#"{"north_m": 12.5, "east_m": -40.0, "radius_m": 20.0}"#;
        assert_eq!(post(addr, Some("Bearer anything"), start).await, 403);
    }
}
