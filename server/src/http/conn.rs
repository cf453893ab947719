//! The accept loop (docs/reliability.md, "Connections and slow clients"):
//! HTTP/1 and HTTP/2 through hyper with a header-read timeout, a cap on open
//! connections per peer IP address, and graceful shutdown.
//!
//! A connection beyond the per-address cap gets a 503 problem+json with
//! `Connection: close` and is closed; it never reaches the router.

use super::metrics;
use axum::Router;
use axum::body::Body;
use axum::extract::ConnectInfo;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto::Builder;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use std::collections::HashMap;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceExt;

/// Default time a client has to send a request head.
pub const DEFAULT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Default number of open connections allowed from one IP address.
pub const DEFAULT_MAX_CONNECTIONS_PER_ADDRESS: usize = 64;
/// Time a refused connection gets to receive its 503 before it is closed.
const REFUSAL_LINGER: Duration = Duration::from_secs(1);

/// The connection limits of [`serve`].
#[derive(Debug, Clone, Copy)]
pub struct ConnLimits {
    /// Time to read a request head (and the first bytes of a connection).
    pub header_read_timeout: Duration,
    /// Open connections allowed from one IP address.
    pub max_per_address: usize,
}

/// Open connections per peer IP address.
#[derive(Debug, Default)]
struct AddressCounts(Mutex<HashMap<IpAddr, usize>>);

/// One open connection counted against its address; uncounted when dropped.
struct AddressSlot {
    counts: Arc<AddressCounts>,
    ip: IpAddr,
}

impl AddressCounts {
    /// A slot for `ip`, or `None` when `ip` already has `max` open connections.
    fn claim(self: &Arc<Self>, ip: IpAddr, max: usize) -> Option<AddressSlot> {
        let ip = ip.to_canonical();
        let mut counts = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let open = counts.entry(ip).or_insert(0);
        if *open >= max {
            return None;
        }
        *open += 1;
        Some(AddressSlot { counts: self.clone(), ip })
    }
}

impl Drop for AddressSlot {
    fn drop(&mut self) {
        let mut counts = self.counts.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(open) = counts.get_mut(&self.ip) {
            *open -= 1;
            if *open == 0 {
                counts.remove(&self.ip);
            }
        }
    }
}

/// The answer of a refused connection.
fn refusal(max: usize) -> Vec<u8> {
    let detail = format!("too many open connections from this address (the limit is {max}); retry shortly");
    let problem = super::error::problem(axum::http::StatusCode::SERVICE_UNAVAILABLE, detail, vec![]);
    let body = serde_json::to_vec(&problem).unwrap_or_default();
    let mut out = format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: {}\r\ncontent-length: {}\r\nretry-after: 1\r\n\
         connection: close\r\n\r\n",
        trackerr_api::problem::PROBLEM_JSON,
        body.len()
    )
    .into_bytes();
    out.extend_from_slice(&body);
    out
}

/// Sends the 503 of a refused connection, then closes it after reading what
/// the client sent (so the answer is not lost to a reset), within [`REFUSAL_LINGER`].
async fn refuse(mut stream: TcpStream, answer: Arc<[u8]>) {
    let _ = tokio::time::timeout(REFUSAL_LINGER, async move {
        stream.write_all(&answer).await?;
        stream.shutdown().await?;
        let mut sink = [0u8; 4096];
        while stream.read(&mut sink).await? > 0 {}
        Ok::<(), std::io::Error>(())
    })
    .await;
}

/// Errors of `accept` that concern one connection only (the next accept may succeed).
fn is_connection_error(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::{ConnectionAborted, ConnectionRefused, ConnectionReset};
    matches!(e.kind(), ConnectionRefused | ConnectionAborted | ConnectionReset)
}

/// Serves `router` on `listener` until `signal` resolves; then stops
/// accepting, asks every open connection to finish its request in progress
/// and close, and resolves once all are closed (the caller bounds that wait).
pub async fn serve(listener: TcpListener, router: Router, limits: ConnLimits, signal: impl Future<Output = ()>) {
    let mut builder = Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
    builder.http2().timer(TokioTimer::new());
    let builder = Arc::new(builder);
    let graceful = GracefulShutdown::new();
    let counts = Arc::new(AddressCounts::default());
    let answer: Arc<[u8]> = refusal(limits.max_per_address).into();
    let mut signal = std::pin::pin!(signal);
    loop {
        let (stream, peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) if is_connection_error(&e) => continue,
                Err(e) => {
                    // E.g. out of file descriptors: wait instead of spinning.
                    tracing::error!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            () = &mut signal => break,
        };
        let Some(slot) = counts.claim(peer.ip(), limits.max_per_address) else {
            metrics::connection_refused();
            tracing::debug!(%peer, "connection refused: per-address limit");
            tokio::spawn(refuse(stream, answer.clone()));
            continue;
        };
        let _ = stream.set_nodelay(true);
        let service = router.clone().map_request(move |request: axum::http::Request<Incoming>| {
            let mut request = request.map(Body::new);
            request.extensions_mut().insert(ConnectInfo(peer));
            request
        });
        let builder = builder.clone();
        let watcher = graceful.watcher();
        tokio::spawn(async move {
            let _open = metrics::connection_opened();
            let conn = builder.serve_connection_with_upgrades(TokioIo::new(stream), TowerToHyperService::new(service));
            if let Err(e) = watcher.watch(conn).await {
                if e.downcast_ref::<hyper::Error>().is_some_and(hyper::Error::is_timeout) {
                    metrics::header_timeout();
                }
                tracing::trace!(%peer, "connection ended: {e}");
            }
            drop(slot);
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn address_slots_are_counted_and_released() {
        let counts = Arc::new(AddressCounts::default());
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let mapped: IpAddr = "::ffff:10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let first = counts.claim(a, 2).unwrap();
        let second = counts.claim(mapped, 2).expect("the second of two");
        assert!(counts.claim(a, 2).is_none(), "an IPv4-mapped address counts as the same address");
        let other = counts.claim(b, 2).expect("another address has its own count");
        drop(first);
        let third = counts.claim(a, 2).expect("a released slot is free again");
        drop((second, third, other));
        assert!(counts.0.lock().unwrap().is_empty(), "no entry left for closed connections");
    }

    #[test]
    fn the_refusal_is_a_complete_problem_answer() {
        let text = String::from_utf8(refusal(3)).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 503 "));
        assert!(head.contains("content-type: application/problem+json"));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let problem: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(problem["status"], 503);
        assert!(problem["detail"].as_str().unwrap().contains("limit is 3"));
    }
}
