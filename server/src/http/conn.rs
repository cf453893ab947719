//! The accept loop (docs/reliability.md, "Connections and slow clients"):
//! HTTP/1.1 through hyper with a header-read timeout, a cap on open
//! connections per peer IP address, and graceful shutdown.
//!
//! A connection beyond the per-address cap gets a 503 problem+json with
//! `Connection: close` and is closed; it never reaches the router.
//!
//! hyper answers a request head it cannot parse itself, with an empty body:
//! 400 (bad method, target, version or header line), 414 (a target over
//! 65,534 bytes) and 431 (more than 100 header fields, or a head over its
//! read buffer of about 400 KB). [`ProblemIo`] rewrites those answers into
//! problem+json on their way out; smaller oversized heads are answered by
//! [`super::head_limits`] with the sizes in the message.

use super::metrics;
use axum::Router;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::StatusCode;
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use std::collections::HashMap;
use std::future::Future;
use std::io::IoSlice;
use std::net::IpAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, ready};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceExt;
use trackerr_api::problem::FieldError;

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
    let problem = super::error::problem(StatusCode::SERVICE_UNAVAILABLE, detail, vec![]);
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

/// The problem+json answer replacing hyper's empty answer `head` (a complete
/// response head, nothing after it) when it is one of hyper's own parse-error
/// answers: status 400, 414 or 431 with `content-length: 0`. Our handlers
/// never send those (every error answer of the router has a problem body, see
/// `problem_for_bare_errors`), so the match cannot catch one of theirs.
fn problem_for_bare_answer(head: &[u8]) -> Option<Vec<u8>> {
    const LONGEST: usize = 256;
    if head.len() > LONGEST {
        return None;
    }
    let head = std::str::from_utf8(head).ok()?.strip_suffix("\r\n\r\n")?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next()?;
    let (version, rest) = status_line.split_once(' ')?;
    if !matches!(version, "HTTP/1.1" | "HTTP/1.0") {
        return None;
    }
    let (status, field, detail) = match rest {
        "400 Bad Request" => (
            StatusCode::BAD_REQUEST,
            "head",
            "the request head does not parse (its method, target, version or a header line)".to_string(),
        ),
        "414 URI Too Long" => {
            (StatusCode::URI_TOO_LONG, "uri", format!("the request target is longer than {} bytes", u16::MAX - 1))
        }
        "431 Request Header Fields Too Large" => (
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers",
            format!(
                "the request head has more than {HYPER_MAX_HEADERS} header fields or is larger than the server reads"
            ),
        ),
        _ => return None,
    };
    let mut kept = Vec::new();
    let mut empty_body = false;
    for line in lines {
        let (name, value) = line.split_once(": ")?;
        match name.to_ascii_lowercase().as_str() {
            "content-length" if value == "0" => empty_body = true,
            "date" | "connection" => kept.push(line),
            _ => return None,
        }
    }
    if !empty_body {
        return None;
    }
    let problem = super::error::problem(status, detail.clone(), vec![FieldError::new(field, detail)]);
    let body = serde_json::to_vec(&problem).ok()?;
    let mut out = format!(
        "{status_line}\r\ncontent-type: {}\r\ncontent-length: {}\r\n",
        trackerr_api::problem::PROBLEM_JSON,
        body.len()
    );
    for line in kept.iter().filter(|l| !l.to_ascii_lowercase().starts_with("connection:")) {
        out.push_str(line);
        out.push_str("\r\n");
    }
    out.push_str("connection: close\r\n\r\n");
    let mut out = out.into_bytes();
    out.extend_from_slice(&body);
    Some(out)
}

/// hyper's default limit on header fields in a request head.
const HYPER_MAX_HEADERS: usize = 100;

/// The connection's stream, with hyper's empty parse-error answers rewritten
/// into problem+json ([`problem_for_bare_answer`]).
pub struct ProblemIo<S> {
    inner: S,
    /// A rewritten answer not yet written out, and how much of it was.
    pending: Vec<u8>,
    written: usize,
}

impl<S> ProblemIo<S> {
    /// Wraps `inner`.
    pub fn new(inner: S) -> Self {
        Self { inner, pending: Vec::new(), written: 0 }
    }
}

impl<S: AsyncWrite + Unpin> ProblemIo<S> {
    /// Writes out what is left of a rewritten answer.
    fn poll_drain(&mut self, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        while self.written < self.pending.len() {
            let n = ready!(Pin::new(&mut self.inner).poll_write(cx, &self.pending[self.written..]))?;
            if n == 0 {
                return Poll::Ready(Err(std::io::ErrorKind::WriteZero.into()));
            }
            self.written += n;
        }
        self.pending = Vec::new();
        self.written = 0;
        Poll::Ready(Ok(()))
    }

    /// Takes `buf` in full when it is one of hyper's bare answers (queued, rewritten).
    fn poll_rewrite(&mut self, cx: &mut Context<'_>, buf: &[u8]) -> Option<Poll<std::io::Result<usize>>> {
        let answer = problem_for_bare_answer(buf)?;
        self.pending = answer;
        self.written = 0;
        Some(match self.poll_drain(cx) {
            Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
            // Accepted: the rest is written by the next write, flush or shutdown.
            _ => Poll::Ready(Ok(buf.len())),
        })
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for ProblemIo<S> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for ProblemIo<S> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<std::io::Result<usize>> {
        let this = &mut *self;
        ready!(this.poll_drain(cx))?;
        if let Some(answer) = this.poll_rewrite(cx, buf) {
            return answer;
        }
        Pin::new(&mut this.inner).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        let this = &mut *self;
        ready!(this.poll_drain(cx))?;
        let total: usize = bufs.iter().map(|b| b.len()).sum();
        if total <= 256 {
            let joined: Vec<u8> = bufs.iter().flat_map(|b| b.iter().copied()).collect();
            if let Some(answer) = this.poll_rewrite(cx, &joined) {
                return answer;
            }
        }
        Pin::new(&mut this.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        ready!(self.poll_drain(cx))?;
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        ready!(self.poll_drain(cx))?;
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// Serves `router` on `listener` until `signal` resolves; then stops
/// accepting, asks every open connection to finish its request in progress
/// and close, and resolves once all are closed (the caller bounds that wait).
/// With `tls`, every connection is TLS ([`super::tls`]): its handshake must
/// complete within the header-read timeout, and a connection that starts
/// with anything but a TLS handshake is answered 400 problem+json and closed.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnLimits,
    tls: Option<Arc<super::tls::Tls>>,
    signal: impl Future<Output = ()>,
) {
    let mut builder = http1::Builder::new();
    builder.timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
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
        let service = TowerToHyperService::new(service);
        let (acceptor, builder, watcher) = (tls.as_ref().map(|t| t.acceptor()), builder.clone(), graceful.watcher());
        let handshake_timeout = limits.header_read_timeout;
        tokio::spawn(async move {
            let _open = metrics::connection_opened();
            let ended = match acceptor {
                None => watcher.watch(builder.serve_connection(TokioIo::new(ProblemIo::new(stream)), service)).await,
                Some(acceptor) => {
                    let Some(stream) = handshake(stream, &acceptor, handshake_timeout, peer).await else { return };
                    watcher.watch(builder.serve_connection(TokioIo::new(ProblemIo::new(stream)), service)).await
                }
            };
            if let Err(e) = ended {
                if e.is_timeout() {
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

/// The TLS side of a new connection, or `None` (after answering a plain-HTTP
/// request, or when the handshake fails or takes longer than `timeout`).
async fn handshake(
    mut stream: TcpStream,
    acceptor: &tokio_rustls::TlsAcceptor,
    timeout: Duration,
    peer: std::net::SocketAddr,
) -> Option<tokio_rustls::server::TlsStream<TcpStream>> {
    let accepted = tokio::time::timeout(timeout, async {
        let mut first = [0u8; 1];
        if stream.peek(&mut first).await? == 0 {
            return Ok(None);
        }
        if first[0] != super::tls::HANDSHAKE_RECORD {
            // Answer, then read what the client sent so the answer is not lost to a reset.
            stream.write_all(&super::tls::plain_http_answer()).await?;
            stream.shutdown().await?;
            let mut sink = [0u8; 4096];
            while stream.read(&mut sink).await? > 0 {}
            return Ok(None);
        }
        acceptor.accept(stream).await.map(Some)
    })
    .await;
    match accepted {
        Ok(Ok(stream)) => stream,
        Ok(Err(e)) => {
            tracing::debug!(%peer, "TLS handshake failed: {e}");
            None
        }
        Err(_) => {
            metrics::header_timeout();
            tracing::debug!(%peer, "TLS handshake timed out");
            None
        }
    }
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

    #[test]
    fn hyper_bare_answers_become_problems() {
        let bare = b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: Fri, 18 Dec 2026 23:01:32 GMT\r\n\r\n";
        let text = String::from_utf8(problem_for_bare_answer(bare).expect("rewritten")).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 431 Request Header Fields Too Large\r\n"), "{head}");
        assert!(head.contains("content-type: application/problem+json"), "{head}");
        assert!(head.contains(&format!("content-length: {}", body.len())), "{head}");
        assert!(head.contains("date: Fri, 18 Dec 2026 23:01:32 GMT") && head.contains("connection: close"), "{head}");
        let problem: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!((problem["status"].as_u64(), problem["errors"][0]["field"].as_str()), (Some(431), Some("headers")));
        for (bare, field) in [
            &b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\n\r\n"[..],
            b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\n\r\n",
        ]
        .into_iter()
        .zip(["uri", "head"])
        {
            let text = String::from_utf8(problem_for_bare_answer(bare).expect("rewritten")).unwrap();
            assert_eq!(text.matches("connection: close").count(), 1, "{text}");
            assert!(text.contains(&format!("\"field\":\"{field}\"")), "{text}");
        }
        // Answers with a body, other statuses, or more than a head are left alone.
        for other in [
            &b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 12\r\n\r\n"[..],
            b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n",
            b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\ncontent-type: text/plain\r\n\r\n",
            b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\nx",
        ] {
            assert!(problem_for_bare_answer(other).is_none(), "{}", String::from_utf8_lossy(other));
        }
    }

    #[tokio::test]
    async fn problem_io_writes_the_rewritten_answer() {
        let (client, server) = tokio::io::duplex(64);
        let mut io = ProblemIo::new(server);
        let bare = b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\n\r\n";
        let writer = tokio::spawn(async move {
            assert_eq!(io.write(bare).await.unwrap(), bare.len(), "the bare answer is taken whole");
            io.write_all(b"").await.unwrap();
            io.shutdown().await.unwrap();
        });
        let mut out = String::new();
        let mut client = client;
        client.read_to_string(&mut out).await.unwrap();
        writer.await.unwrap();
        assert!(out.starts_with("HTTP/1.1 414 URI Too Long\r\ncontent-type: application/problem+json"), "{out}");
        assert!(out.ends_with('}'), "the whole body, through a 64-byte pipe: {out}");
    }
}
