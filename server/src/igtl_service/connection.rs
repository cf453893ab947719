//! One client of the OpenIGTLink server: frames in, answers out.
//!
//! Frames are answered in order, each with its replies ([`super::answer`])
//! or a STATUS. A message the codec refuses is answered with a STATUS and
//! counted; after [`Limits::max_errors`] of them the connection is closed
//! (with a last STATUS saying why), as it is when the framing is lost. A
//! client that does not read its answers for [`WRITE_TIMEOUT`], or stops in
//! the middle of a message for [`Limits::partial_timeout`], is dropped.
//! Each connection is its own task: none can stall another.

use super::answer::{Answerer, Outcome};
use super::framer::{Event, Framer};
use super::status::{Refusal, code};
use crate::igtl::{Content, DecoderConfig, Message, Timestamp, encode};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::watch;

/// Longest a client may take to accept a batch of answers before it is dropped.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// Answers buffered before they are written, bytes.
const FLUSH_AT: usize = 64 << 10;

/// Bounds of one connection.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// The codec's bounds.
    pub decoder: DecoderConfig,
    /// Refused messages (bad CRC, bad body, unknown type or version, body
    /// over the bound) after which the connection is closed.
    pub max_errors: u32,
    /// Longest silence in the middle of a message before the connection is
    /// closed (between messages a client may be silent for ever).
    pub partial_timeout: Duration,
}

/// Default [`Limits::partial_timeout`].
pub const DEFAULT_PARTIAL_TIMEOUT: Duration = Duration::from_secs(10);

/// Counts a connection's refused messages and says when to close it.
pub struct ErrorCount {
    count: u32,
    max: u32,
}

impl ErrorCount {
    /// A count with the limit `max` (at least 1).
    pub fn new(max: u32) -> Self {
        ErrorCount { count: 0, max: max.max(1) }
    }

    /// Sends `status`, the answer to a refused message, and counts it; when
    /// that reaches the limit, adds the closing STATUS and says to close.
    pub fn refuse(&mut self, status: &Message, out: &mut Vec<u8>) -> bool {
        push(out, status);
        self.count += 1;
        if self.count < self.max {
            return false;
        }
        let last = Refusal::new(
            code::INVALID,
            "too many errors",
            format!("closing the connection after {} refused messages", self.count),
        );
        push(out, &last.to_message(status.version, "", status.timestamp, 0));
        true
    }
}

/// Appends the encoded `message`; a reply that cannot be encoded (it never
/// should) is logged and left out.
pub fn push(out: &mut Vec<u8>, message: &Message) {
    match encode(message) {
        Ok(bytes) => out.extend_from_slice(&bytes),
        Err(e) => tracing::error!(error = %e, device = %message.device_name, "cannot encode an OpenIGTLink reply"),
    }
}

/// The STATUS answering a refused message of the codec.
pub fn refused_status(event_error: &crate::igtl::DecodeError) -> Message {
    let header = event_error.header.as_deref();
    Refusal::protocol(&event_error.error).to_message(
        header.map_or(1, |h| h.version),
        header.map_or("", |h| h.device_name.as_str()),
        header.map_or(Timestamp { seconds: 0, fraction: 0 }, |h| h.timestamp),
        0,
    )
}

/// Serves one client until it leaves, the connection must close, or shutdown.
pub async fn serve(stream: TcpStream, answerer: Arc<Answerer>, limits: Limits, mut shutdown: watch::Receiver<bool>) {
    let peer = stream.peer_addr().ok();
    let (mut reader, mut writer) = stream.into_split();
    let mut framer = Framer::new(limits.decoder);
    let mut errors = ErrorCount::new(limits.max_errors);
    let mut out = Vec::new();
    loop {
        let mut close = false;
        while let Some(event) = framer.next_event() {
            match event {
                Event::Message { message, .. } => match answerer.answer(&message).await {
                    Outcome::Replies(replies) => replies.iter().for_each(|r| push(&mut out, r)),
                    // A STATUS is never answered (two peers would answer each other forever).
                    Outcome::NotOurs(_) if matches!(message.content, Content::Status(_)) => {}
                    Outcome::NotOurs(refusal) | Outcome::Refused(refusal) => push(
                        &mut out,
                        &refusal.to_message(
                            message.version,
                            &message.device_name,
                            message.timestamp,
                            message.message_id,
                        ),
                    ),
                },
                Event::Unknown { header, .. } => {
                    let refusal = Refusal::new(
                        code::UNKNOWN_INSTRUCTION,
                        "unknown type",
                        format!("message type {:?} is not one trackerr reads", header.type_name),
                    );
                    let status = refusal.to_message(header.version, &header.device_name, header.timestamp, 0);
                    close = errors.refuse(&status, &mut out);
                }
                Event::Refused { error, fatal } => {
                    tracing::debug!(?peer, %error, "OpenIGTLink message refused");
                    close = errors.refuse(&refused_status(&error), &mut out) || fatal;
                }
            }
            if close {
                break;
            }
            if out.len() >= FLUSH_AT && !flush(&mut writer, &mut out).await {
                return;
            }
        }
        if !flush(&mut writer, &mut out).await || close {
            return;
        }
        tokio::select! {
            read = framer.fill_within(&mut reader, limits.partial_timeout) => match read {
                Ok(true) => {}
                Ok(false) => return,
                Err(e) => {
                    tracing::debug!(?peer, error = %e, "OpenIGTLink client read failed");
                    return;
                }
            },
            () = stopped(&mut shutdown) => return,
        }
    }
}

/// Resolves when the server starts shutting down.
pub async fn stopped(shutdown: &mut watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|stopping| *stopping).await;
}

/// Writes `out` (then empties it) within [`WRITE_TIMEOUT`]; `false` when the client is gone or too slow.
pub async fn flush(writer: &mut (impl AsyncWriteExt + Unpin), out: &mut Vec<u8>) -> bool {
    if out.is_empty() {
        return true;
    }
    let ok = matches!(tokio::time::timeout(WRITE_TIMEOUT, writer.write_all(out)).await, Ok(Ok(())));
    out.clear();
    ok
}
