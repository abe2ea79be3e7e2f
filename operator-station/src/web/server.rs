//! The dashboard's HTTP glue (axum): the page's three files, embedded, and
//! the WebSocket `/ws` that sends each page the dashboard's messages at
//! 25 Hz and hands what the page sends to the [`Dashboard`].
//!
//! Each page's socket is split: its reader hands every message to the
//! dashboard as it arrives, whatever its writer is waiting for (a page
//! that takes its messages slowly still has its e-stop read at once, and
//! its sticks stamped when they arrive, not when a send is done).

use std::net::SocketAddr;
use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use tokio::sync::{mpsc, watch};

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
/// Error answers waiting for a page's writer; more are dropped (the page
/// is sending junk faster than it reads).
const ERRORS_QUEUED: usize = 8;
/// How long a stopping server waits for its HTTP connections to finish.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// The running server. Dropped, it stops listening and closes every
/// page's connection.
pub struct WebServer {
    addr: SocketAddr,
    shutdown: watch::Sender<bool>,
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
        // The accept loop, the HTTP connections and every page's loop
        // watch this; axum runs them in tasks of their own.
        self.shutdown.send_replace(true);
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
        .route("/ws", get(upgrade));
    let (shutdown, stop) = watch::channel(false);
    let app = app.with_state(Shared {
        dashboard,
        loopback,
        stop: stop.clone(),
    });
    tokio::spawn(async move {
        let mut graceful = stop.clone();
        let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
            let _ = graceful.wait_for(|stop| *stop).await;
        });
        let mut deadline = stop;
        let forced = async move {
            let _ = deadline.wait_for(|stop| *stop).await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        };
        tokio::select! {
            served = serve => {
                if let Err(e) = served {
                    tracing::warn!(error = %e, "the dashboard server stopped");
                }
            }
            () = forced => tracing::debug!("the dashboard's HTTP connections did not finish in time"),
        }
    });
    let server = WebServer { addr, shutdown };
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
    /// True once the server stops.
    stop: watch::Receiver<bool>,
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
    let Shared { dashboard, stop, .. } = shared;
    ws.max_message_size(MAX_PAGE_MESSAGE)
        .max_frame_size(MAX_PAGE_MESSAGE)
        .on_upgrade(move |socket: WebSocket| {
            let (sink, stream) = socket.split();
            page(sink, stream, dashboard, stop)
        })
}

/// One page, until it goes, its socket fails or the server stops: the
/// reader and the writer run side by side, so a send that waits (up to
/// [`SEND_TIMEOUT`]) never keeps a message from being read.
async fn page<W, R>(mut sink: W, mut stream: R, dashboard: Dashboard, mut stop: watch::Receiver<bool>)
where
    W: Sink<Message> + Unpin,
    R: Stream<Item = Result<Message, axum::Error>> + Unpin,
{
    let (mut client, _guard) = dashboard.connect();
    let id = client.id();
    let (errors_tx, mut errors_rx) = mpsc::channel::<String>(ERRORS_QUEUED);
    let reader = async {
        while let Some(incoming) = stream.next().await {
            let refused = match incoming {
                Ok(Message::Text(text)) => dashboard.handle_text(id, text.as_str()).err(),
                Ok(Message::Binary(_)) => {
                    dashboard.count_bad();
                    Some(BadMessage::Binary)
                }
                Ok(Message::Ping(_) | Message::Pong(_)) => None,
                Ok(Message::Close(_)) => return,
                Err(e) => {
                    // Oversized or broken frames end up here too.
                    tracing::debug!(error = %e, "dashboard page connection failed");
                    return;
                }
            };
            if let Some(bad) = refused {
                tracing::debug!(error = %bad, "refused a dashboard message");
                if let Ok(text) = serde_json::to_string(&ErrorMessage::new(&bad)) {
                    // Never waits: a page that sends junk faster than it
                    // reads misses some answers.
                    let _ = errors_tx.try_send(text);
                }
            }
        }
    };
    let writer = async {
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / STATE_HZ));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            let texts = tokio::select! {
                _ = tick.tick() => dashboard.outgoing(&mut client),
                Some(text) = errors_rx.recv() => vec![text],
            };
            for text in texts {
                if !send(&mut sink, text).await {
                    return;
                }
            }
        }
    };
    tokio::select! {
        () = reader => {}
        () = writer => {}
        _ = stop.wait_for(|stop| *stop) => {}
    }
}

/// Sends one text; false if the page is gone or takes too long.
async fn send<W: Sink<Message> + Unpin>(sink: &mut W, text: String) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, sink.send(Message::text(text))).await,
        Ok(Ok(()))
    )
}

/// The server over real loopback sockets, without a browser (that is
/// `tests/tests/dashboard_browser.rs`), and one page's loop over a socket
/// that takes nothing. Protects against assets served without their types
/// or policy, a WebSocket that another site's page could open in the
/// operator's browser, a page whose slow socket keeps its e-stop unread,
/// and pages that outlive the server.
#[cfg(test)]
mod tests {
    use std::pin::Pin;
    use std::task::{Context, Poll};
    use std::time::Instant;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;
    use crate::view::SharedView;
    use crate::web::testing;

    /// A socket whose sends never finish: a page that reads nothing.
    struct Stuck;

    impl Sink<Message> for Stuck {
        type Error = std::convert::Infallible;

        fn poll_ready(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Poll::Pending
        }

        fn start_send(self: Pin<&mut Self>, _: Message) -> Result<(), Self::Error> {
            Ok(())
        }

        fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Poll::Pending
        }

        fn poll_close(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Poll::Pending
        }
    }

    #[tokio::test]
    async fn a_page_whose_socket_takes_nothing_still_has_its_estop_read() {
        let d = Dashboard::new();
        d.attach(testing::link(), Instant::now(), SharedView::default());
        let (tx, mut rx) = mpsc::unbounded_channel::<Result<Message, axum::Error>>();
        let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
        let (_stop_tx, stop) = watch::channel(false);
        let served = tokio::spawn(page(Stuck, stream, d.clone(), stop));
        // The writer is stuck in its first send by now.
        tokio::time::sleep(Duration::from_millis(200)).await;
        tx.send(Ok(Message::text(r#"{"type":"estop"}"#)))
            .expect("the page reads");
        // The page ends when its writer gives up (SEND_TIMEOUT); its reader
        // read the e-stop long before.
        tokio::time::timeout(Duration::from_secs(30), served)
            .await
            .expect("the page gives up on its socket")
            .expect("no panic");
        assert!(d.lock().estop_pending, "the e-stop was not read while a send waited");
        assert_eq!(d.0.clients.load(std::sync::atomic::Ordering::Relaxed), 0);
        drop(tx);
    }

    #[tokio::test]
    async fn a_stopped_server_closes_every_page() {
        let d = Dashboard::new();
        let server = start(SocketAddr::from(([127, 0, 0, 1], 0)), d.clone())
            .await
            .expect("serve");
        let addr = server.local_addr();
        let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
        s.write_all(upgrade_request(addr, &format!("http://{addr}")).as_bytes())
            .await
            .expect("write");
        // The head, then the page's first messages.
        let mut got = Vec::new();
        let mut buf = vec![0u8; 64 * 1024];
        let served = async {
            loop {
                let head_end = got.windows(4).position(|w| w == b"\r\n\r\n");
                if head_end.is_some_and(|end| got.len() > end + 4 + 2) {
                    break;
                }
                match s.read(&mut buf).await {
                    Ok(0) | Err(_) => panic!("closed early: {}", String::from_utf8_lossy(&got)),
                    Ok(n) => got.extend_from_slice(&buf[..n]),
                }
            }
        };
        tokio::time::timeout(Duration::from_secs(20), served)
            .await
            .expect("the page is served");
        assert!(got.starts_with(b"HTTP/1.1 101"), "{}", String::from_utf8_lossy(&got));
        assert_eq!(d.0.clients.load(std::sync::atomic::Ordering::Relaxed), 1);

        drop(server);
        let closed = async {
            loop {
                match s.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {}
                }
            }
        };
        tokio::time::timeout(Duration::from_secs(20), closed)
            .await
            .expect("the page's connection closes when the server stops");
        let gone = async {
            while d.0.clients.load(std::sync::atomic::Ordering::Relaxed) > 0 {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        };
        tokio::time::timeout(Duration::from_secs(20), gone)
            .await
            .expect("the page's loop ends");
    }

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
