//! `dashboard-demo`: `operator-station demo --input web --ui web
//! --web-listen 127.0.0.1:0 --quiet` built from this very workspace, for
//! `tests/tests/dashboard_browser.rs` (cargo builds it with the test, so
//! the browser never meets a stale `operator-station`). Prints
//! `dashboard: http://ADDR/` on stderr, as the real one does.
//!
//! Usage: `dashboard-demo [TIME_LIMIT_S]` (default 90).

use std::net::SocketAddr;

use anyhow::Context;
use operator_station::demo::{self, DemoOptions};
use robot_daemon::serve::config::ServeConfig;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let time_limit_s = match std::env::args().nth(1) {
        Some(arg) => arg
            .parse::<f64>()
            .with_context(|| format!("time limit `{arg}`: expected seconds"))?,
        None => 90.0,
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_ansi(false)
        .with_writer(std::io::stderr)
        .init();
    demo::run(DemoOptions {
        robot: ServeConfig {
            backend: Some("sim".into()),
            ..ServeConfig::default()
        },
        input: "web".into(),
        status_line: false,
        time_limit_s: Some(time_limit_s),
        devices: Default::default(),
        interrupt: None,
        web_listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        record: None,
    })
    .await?;
    Ok(())
}
