//! The dashboard's HTTP glue (axum): the page's three files, embedded, and
//! the WebSocket `/ws` that sends each page the dashboard's messages at
//! 25 Hz and hands what the page sends to the [`Dashboard`].

use std::net::SocketAddr;
use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use tokio::task::JoinHandle;

use super::Dashboard;
use super::core::{BadMessage, ErrorMessage, origin_allowed};

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const STYLE_CSS: &str = include_str!("assets/style.css");

/// The page loads nothing from elsewhere and talks only to this server.
const CSP: &str = "default-src 'self'; img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'";

/// State messages per second to each page.
pub const STATE_HZ: f64 = 25.0;
/// A page that takes no message for this long is dropped.
const SEND_TIMEOUT: Duration = Duration::from_secs(2);
/// Largest message a page may send (bytes).
const MAX_PAGE_MESSAGE: usize = 16 * 1024;

/// The running server; stops when dropped.
pub struct WebServer {
    addr: SocketAddr,
    task: JoinHandle<()>,
}

impl WebServer {
    /// Where it listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }
}

impl Drop for WebServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// The dashboard could not be served.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    /// The listening socket.
    #[error(
        "cannot serve the dashboard on {addr}: {source} (another program may have the port: choose another with \
         --web-listen ADDR, port 0 for any free one, or turn the dashboard off with --ui none)"
    )]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// Serves `dashboard` on `listen` (port 0: any free port) and says where on
/// stderr (`dashboard: http://ADDR/`); call inside tokio.
pub async fn start(listen: SocketAddr, dashboard: Dashboard) -> Result<WebServer, WebError> {
    let bind_error = |source| WebError::Bind { addr: listen, source };
    let listener = tokio::net::TcpListener::bind(listen).await.map_err(bind_error)?;
    let addr = listener.local_addr().map_err(bind_error)?;
    let loopback = addr.ip().is_loopback();
    if !loopback {
        tracing::warn!(
            %addr,
            "the dashboard is served beyond this machine: anyone who reaches {addr} can drive the robot"
        );
    }
    let app = Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route(
            "/app.js",
            get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/style.css",
            get(|| async { asset("text/css; charset=utf-8", STYLE_CSS) }),
        )
        .route("/ws", get(upgrade))
        .with_state(Shared { dashboard, loopback });
    let task = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::warn!(error = %e, "the dashboard server stopped");
        }
    });
    let server = WebServer { addr, task };
    // The keyboard input may have the terminal in raw mode: CR LF there.
    let end = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        "\r\n"
    } else {
        "\n"
    };
    eprint!("dashboard: {}{end}", server.url());
    Ok(server)
}

#[derive(Clone)]
struct Shared {
    dashboard: Dashboard,
    loopback: bool,
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-store"),
            (header::CONTENT_SECURITY_POLICY, CSP),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

async fn upgrade(State(shared): State<Shared>, headers: HeaderMap, ws: WebSocketUpgrade) -> Response {
    let text = |name| headers.get(name).and_then(|v| v.to_str().ok());
    if !origin_allowed(text(header::HOST), text(header::ORIGIN), shared.loopback) {
        tracing::warn!(
            host = ?text(header::HOST),
            origin = ?text(header::ORIGIN),
            "refused a dashboard connection from another site"
        );
        return (
            StatusCode::FORBIDDEN,
            "the dashboard accepts connections from its own page only",
        )
            .into_response();
    }
    let dashboard = shared.dashboard;
    ws.max_message_size(MAX_PAGE_MESSAGE)
        .max_frame_size(MAX_PAGE_MESSAGE)
        .on_upgrade(move |socket| page(socket, dashboard))
}

/// One page, until it goes.
async fn page(mut socket: WebSocket, dashboard: Dashboard) {
    let (mut client, _guard) = dashboard.connect();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / STATE_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            incoming = socket.recv() => {
                let refused = match incoming {
                    Some(Ok(Message::Text(text))) => dashboard.handle_text(text.as_str()).err(),
                    Some(Ok(Message::Binary(_))) => {
                        dashboard.count_bad();
                        Some(BadMessage::Binary)
                    }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => None,
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Err(e)) => {
                        // Oversized or broken frames end up here too.
                        tracing::debug!(error = %e, "dashboard page connection failed");
                        break;
                    }
                };
                if let Some(bad) = refused {
                    tracing::debug!(error = %bad, "refused a dashboard message");
                    if let Ok(text) = serde_json::to_string(&ErrorMessage::new(&bad))
                        && !send(&mut socket, text).await
                    {
                        break;
                    }
                }
            }
            _ = tick.tick() => {
                let mut ok = true;
                for text in dashboard.outgoing(&mut client) {
                    ok = send(&mut socket, text).await;
                    if !ok {
                        break;
                    }
                }
                if !ok {
                    break;
                }
            }
        }
    }
}

/// Sends one text; false if the page is gone or takes too long.
async fn send(socket: &mut WebSocket, text: String) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::text(text))).await,
        Ok(Ok(()))
    )
}

/// The server over real loopback sockets, without a browser (that is
/// `tests/tests/dashboard_browser.rs`). Protects against assets served
/// without their types or policy, and a WebSocket that another site's page
/// could open in the operator's browser.
#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    /// The response head (status line and headers) to `request`.
    async fn head(addr: SocketAddr, request: String) -> String {
        let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
        s.write_all(request.as_bytes()).await.expect("write");
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        let read = async {
            while !got.windows(4).any(|w| w == b"\r\n\r\n") {
                match s.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => got.extend_from_slice(&buf[..n]),
                }
            }
        };
        // Generous for a loaded machine; the server answers at once.
        tokio::time::timeout(Duration::from_secs(20), read)
            .await
            .expect("an answer");
        String::from_utf8_lossy(&got).into_owned()
    }

    fn upgrade_request(addr: SocketAddr, origin: &str) -> String {
        format!(
            "GET /ws HTTP/1.1\r\nHost: {addr}\r\nOrigin: {origin}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\
             Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
        )
    }

    #[tokio::test]
    async fn the_page_is_served_and_only_its_own_origin_may_open_the_websocket() {
        let server = start(SocketAddr::from(([127, 0, 0, 1], 0)), Dashboard::new())
            .await
            .expect("serve");
        let addr = server.local_addr();
        assert_eq!(server.url(), format!("http://{addr}/"));
        let page = head(
            addr,
            format!("GET / HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
        )
        .await;
        let lower = page.to_ascii_lowercase();
        assert!(page.starts_with("HTTP/1.1 200"), "{page}");
        assert!(lower.contains("content-type: text/html"), "{page}");
        assert!(lower.contains("content-security-policy: default-src 'self'"), "{page}");
        let js = head(
            addr,
            format!("GET /app.js HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
        )
        .await;
        assert!(
            js.to_ascii_lowercase().contains("content-type: text/javascript"),
            "{js}"
        );

        let evil = head(addr, upgrade_request(addr, "http://evil.example")).await;
        assert!(evil.starts_with("HTTP/1.1 403"), "{evil}");
        let own = head(addr, upgrade_request(addr, &format!("http://{addr}"))).await;
        assert!(own.starts_with("HTTP/1.1 101"), "{own}");

        // The port is taken now: a second server says so and what to do.
        let e = start(addr, Dashboard::new()).await.err().expect("in use").to_string();
        assert!(e.contains(&addr.to_string()) && e.contains("--web-listen"), "{e}");
    }
}
