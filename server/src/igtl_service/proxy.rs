//! The proxy (`--igtl-upstream HOST:PORT`): trackerr connects to an
//! OpenIGTLink server (PLUS, typically), passes its whole stream on to every
//! client of `--igtl` unchanged, and adds, after each frame of a tool it
//! knows, the corrected pose and the error ([`super::answer`]). What the
//! clients send goes to the upstream server unchanged, so that neither side
//! sees a difference but the added messages.
//!
//! When the upstream server goes away (or cannot be reached) trackerr
//! reconnects after [`MIN_BACKOFF`], doubling up to [`MAX_BACKOFF`], and back
//! to the minimum once a connection has carried a message. A client that
//! reads too slowly misses messages (it is [`FANOUT_CAPACITY`] behind) rather
//! than holding back the stream or the others.

use super::answer::{Answerer, Outcome};
use super::connection::{ErrorCount, Limits, WRITE_TIMEOUT, flush, push, refused_status, stopped};
use super::framer::{Event, Framer};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::{broadcast, mpsc, watch};

/// First wait before reconnecting to the upstream server.
pub const MIN_BACKOFF: Duration = Duration::from_millis(200);
/// Longest wait between reconnection attempts.
pub const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// Time allowed to establish the upstream connection.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// Messages a client may fall behind the stream before it misses some.
pub const FANOUT_CAPACITY: usize = 1024;
/// Messages from the clients queued for the upstream server; beyond, dropped.
pub const UPSTREAM_QUEUE: usize = 256;

/// The proxy's shared ends: the stream to the clients, the queue to upstream.
#[derive(Clone)]
pub struct Hub {
    downstream: broadcast::Sender<Arc<[u8]>>,
    upstream: mpsc::Sender<Vec<u8>>,
}

impl Hub {
    /// Starts the upstream task for `address`; it runs until shutdown.
    pub fn start(address: String, answerer: Arc<Answerer>, limits: Limits, shutdown: watch::Receiver<bool>) -> Self {
        let (downstream, _) = broadcast::channel(FANOUT_CAPACITY);
        let (upstream, queue) = mpsc::channel(UPSTREAM_QUEUE);
        tokio::spawn(upstream_loop(address, answerer, limits, downstream.clone(), queue, shutdown));
        Hub { downstream, upstream }
    }

    /// Serves one client: the stream out, its messages up.
    pub async fn serve(&self, stream: TcpStream, limits: Limits, mut shutdown: watch::Receiver<bool>) {
        let mut messages = self.downstream.subscribe();
        let (mut reader, mut writer) = stream.into_split();
        let mut framer = Framer::new(limits.decoder);
        let mut errors = ErrorCount::new(limits.max_errors);
        let mut out = Vec::new();
        loop {
            tokio::select! {
                message = messages.recv() => match message {
                    Ok(bytes) => {
                        let sent = tokio::time::timeout(WRITE_TIMEOUT, writer.write_all(&bytes)).await;
                        if !matches!(sent, Ok(Ok(()))) {
                            return;
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::debug!(missed = n, "an OpenIGTLink client reads too slowly: it missed messages");
                    }
                    Err(broadcast::error::RecvError::Closed) => return,
                },
                read = framer.fill_within(&mut reader, limits.partial_timeout) => {
                    if !matches!(read, Ok(true)) {
                        return;
                    }
                    let mut close = false;
                    while let Some(event) = framer.next_event() {
                        match event {
                            Event::Message { raw, .. } | Event::Unknown { raw, .. } => {
                                // Dropped when upstream is away or behind: the client's
                                // messages are commands, not a stream to replay.
                                let _ = self.upstream.try_send(framer.raw(raw).to_vec());
                            }
                            Event::Refused { error, fatal } => {
                                close = errors.refuse(&refused_status(&error), &mut out) || fatal;
                            }
                        }
                        if close {
                            break;
                        }
                    }
                    if !flush(&mut writer, &mut out).await || close {
                        return;
                    }
                }
                () = stopped(&mut shutdown) => return,
            }
        }
    }
}

/// Connects to upstream, relays, reconnects with back-off, until shutdown.
async fn upstream_loop(
    address: String,
    answerer: Arc<Answerer>,
    limits: Limits,
    downstream: broadcast::Sender<Arc<[u8]>>,
    mut queue: mpsc::Receiver<Vec<u8>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut backoff = MIN_BACKOFF;
    loop {
        match tokio::time::timeout(CONNECT_TIMEOUT, TcpStream::connect(&address)).await {
            Ok(Ok(stream)) => {
                let _ = stream.set_nodelay(true);
                tracing::info!(upstream = %address, "OpenIGTLink upstream connected");
                let carried = relay(stream, &answerer, limits, &downstream, &mut queue, &mut shutdown).await;
                if *shutdown.borrow() {
                    return;
                }
                if carried {
                    backoff = MIN_BACKOFF;
                }
                tracing::warn!(upstream = %address, retry_in = ?backoff, "OpenIGTLink upstream closed");
            }
            Ok(Err(e)) => {
                tracing::warn!(upstream = %address, error = %e, retry_in = ?backoff, "cannot connect to the OpenIGTLink upstream")
            }
            Err(_) => {
                tracing::warn!(upstream = %address, retry_in = ?backoff, "OpenIGTLink upstream connection timed out")
            }
        }
        tokio::select! {
            () = tokio::time::sleep(backoff) => {}
            () = stopped(&mut shutdown) => return,
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// Relays one upstream connection until it ends; whether it carried a message.
async fn relay(
    stream: TcpStream,
    answerer: &Answerer,
    limits: Limits,
    downstream: &broadcast::Sender<Arc<[u8]>>,
    queue: &mut mpsc::Receiver<Vec<u8>>,
    shutdown: &mut watch::Receiver<bool>,
) -> bool {
    let (mut reader, mut writer) = stream.into_split();
    let mut framer = Framer::new(limits.decoder);
    let mut carried = false;
    loop {
        tokio::select! {
            read = framer.fill_within(&mut reader, limits.partial_timeout) => {
                if !matches!(read, Ok(true)) {
                    return carried;
                }
                while let Some(event) = framer.next_event() {
                    carried = true;
                    match event {
                        Event::Message { message, raw } => {
                            let _ = downstream.send(framer.raw(raw).into());
                            let mut added = Vec::new();
                            match answerer.answer(&message).await {
                                Outcome::Replies(replies) => replies.iter().for_each(|r| push(&mut added, r)),
                                Outcome::NotOurs(_) => {}
                                Outcome::Refused(refusal) => push(
                                    &mut added,
                                    &refusal.to_message(message.version, &message.device_name, message.timestamp, message.message_id),
                                ),
                            }
                            if !added.is_empty() {
                                let _ = downstream.send(added.into());
                            }
                        }
                        Event::Unknown { raw, .. } => {
                            let _ = downstream.send(framer.raw(raw).into());
                        }
                        Event::Refused { error, fatal } => {
                            tracing::warn!(%error, "the OpenIGTLink upstream sent a message that cannot be read");
                            if fatal {
                                return carried;
                            }
                        }
                    }
                }
            }
            message = queue.recv() => match message {
                Some(bytes) => {
                    let mut bytes = bytes;
                    if !flush(&mut writer, &mut bytes).await {
                        return carried;
                    }
                }
                None => return carried,
            },
            () = stopped(shutdown) => return carried,
        }
    }
}
