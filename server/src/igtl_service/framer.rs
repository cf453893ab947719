//! Messages out of a byte stream, with recovery: a message the codec
//! refuses but can frame (a bad CRC or body, an unknown version) is
//! skipped; a body over the bound is dropped as it arrives, unread, up to
//! [`DISCARD_LIMIT`]; only a header that cannot be read, or a body beyond
//! that, ends the stream.

use crate::igtl::{DecodeError, Decoded, DecoderConfig, HEADER_SIZE, Header, IgtlError, Message, decode};
use std::ops::Range;
use tokio::io::{AsyncRead, AsyncReadExt};

/// Largest body over [`DecoderConfig::max_body`] that is dropped (read and
/// discarded, never buffered) so that the stream goes on; a larger one (a
/// body size of 2⁶⁴ − 1, say) ends the connection.
pub const DISCARD_LIMIT: u64 = 64 << 20;
/// Bytes read at a time.
const READ_CHUNK: usize = 16 << 10;

/// What the next bytes of the stream were.
#[derive(Debug)]
pub enum Event {
    /// A message, and where its bytes are in [`Framer::raw`].
    Message {
        /// The message.
        message: Message,
        /// Its bytes, valid until the next [`Framer::fill`].
        raw: Range<usize>,
    },
    /// A well-framed message of a type the codec does not know.
    Unknown {
        /// Its header.
        header: Header,
        /// Its bytes, valid until the next [`Framer::fill`].
        raw: Range<usize>,
    },
    /// A message refused; `fatal` when the stream cannot go on.
    Refused {
        /// Why.
        error: DecodeError,
        /// Whether the framing is lost (the connection must end).
        fatal: bool,
    },
}

/// A read buffer that yields [`Event`]s.
pub struct Framer {
    buf: Vec<u8>,
    start: usize,
    discard: u64,
    config: DecoderConfig,
    lost: bool,
}

impl Framer {
    /// An empty framer with the codec's bounds.
    pub fn new(config: DecoderConfig) -> Self {
        Framer { buf: Vec::new(), start: 0, discard: 0, config, lost: false }
    }

    /// The bytes of a message [`Framer::next_event`] returned.
    pub fn raw(&self, range: Range<usize>) -> &[u8] {
        &self.buf[range]
    }

    /// The next event among the bytes read, or `None` when more are needed
    /// (or the framing was lost).
    pub fn next_event(&mut self) -> Option<Event> {
        if self.lost {
            return None;
        }
        self.drop_discarded();
        if self.discard > 0 {
            return None;
        }
        let at = self.start;
        match decode(&self.buf[at..], &self.config) {
            Ok(Decoded::NeedMore(_)) => None,
            Ok(Decoded::Message { message, consumed }) => {
                self.start += consumed;
                Some(Event::Message { message, raw: at..at + consumed })
            }
            Ok(Decoded::Unknown { header, consumed }) => {
                self.start += consumed;
                Some(Event::Unknown { header, raw: at..at + consumed })
            }
            Err(error) => {
                let skip = error.skip.map(|n| n as u64).or_else(|| match (&error.error, &error.header) {
                    (IgtlError::BodyTooLarge { size, .. }, Some(_)) if *size <= DISCARD_LIMIT => {
                        Some(size + HEADER_SIZE as u64)
                    }
                    _ => None,
                });
                match skip {
                    Some(n) => {
                        self.discard = n;
                        self.drop_discarded();
                        Some(Event::Refused { error, fatal: false })
                    }
                    None => {
                        self.lost = true;
                        Some(Event::Refused { error, fatal: true })
                    }
                }
            }
        }
    }

    /// Whether part of a message has arrived (or a refused body is still
    /// being dropped): the peer owes the rest.
    pub fn partial(&self) -> bool {
        !self.lost && (self.buf.len() > self.start || self.discard > 0)
    }

    /// [`Framer::fill`], but a peer that owes the rest of a message
    /// ([`Framer::partial`]) must send a byte within `patience`; else
    /// `TimedOut`. Between messages a peer may stay silent.
    pub async fn fill_within<R: AsyncRead + Unpin>(
        &mut self,
        reader: &mut R,
        patience: std::time::Duration,
    ) -> std::io::Result<bool> {
        if !self.partial() {
            return self.fill(reader).await;
        }
        match tokio::time::timeout(patience, self.fill(reader)).await {
            Ok(read) => read,
            Err(_) => Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "the rest of a message did not arrive")),
        }
    }

    /// Reads more bytes; `false` at the end of the stream.
    pub async fn fill<R: AsyncRead + Unpin>(&mut self, reader: &mut R) -> std::io::Result<bool> {
        if self.start > 0 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.reserve(READ_CHUNK);
        Ok(reader.read_buf(&mut self.buf).await? > 0)
    }

    fn drop_discarded(&mut self) {
        let available = (self.buf.len() - self.start) as u64;
        let n = self.discard.min(available);
        self.start += n as usize;
        self.discard -= n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::igtl::{Content, Timestamp, Transform, encode};

    fn transform(device: &str) -> Vec<u8> {
        encode(&Message {
            version: 1,
            device_name: device.into(),
            timestamp: Timestamp { seconds: 1, fraction: 0 },
            message_id: 0,
            metadata: vec![],
            content: Content::Transform(Transform { matrix: [0.0; 12] }),
        })
        .unwrap()
    }

    fn devices(framer: &mut Framer) -> Vec<Result<String, bool>> {
        std::iter::from_fn(|| framer.next_event())
            .map(|e| match e {
                Event::Message { message, .. } => Ok(message.device_name),
                Event::Unknown { header, .. } => Ok(header.device_name),
                Event::Refused { fatal, .. } => Err(fatal),
            })
            .collect()
    }

    async fn feed(framer: &mut Framer, bytes: &[u8]) {
        let mut reader = bytes;
        while framer.fill(&mut reader).await.unwrap() {}
    }

    #[tokio::test]
    async fn a_refused_message_is_skipped_and_the_next_one_read() {
        let mut bad = transform("Bad");
        *bad.last_mut().unwrap() ^= 1; // the CRC no longer matches
        let mut bytes = bad;
        bytes.extend(transform("Good"));
        let mut framer = Framer::new(DecoderConfig::default());
        feed(&mut framer, &bytes).await;
        assert_eq!(devices(&mut framer), vec![Err(false), Ok("Good".into())]);
    }

    #[tokio::test]
    async fn an_oversized_body_is_dropped_unread_and_the_stream_goes_on() {
        let config = DecoderConfig { max_body: 1024 };
        let mut big = transform("Big");
        big[42..50].copy_from_slice(&(5000u64).to_be_bytes());
        big.truncate(HEADER_SIZE);
        big.extend(std::iter::repeat_n(0xAB, 5000));
        big.extend(transform("Next"));
        let mut framer = Framer::new(config);
        let mut events = Vec::new();
        // Fed in small pieces: the body is dropped as it arrives.
        for piece in big.chunks(700) {
            feed(&mut framer, piece).await;
            events.extend(devices(&mut framer));
            assert!(framer.buf.len() - framer.start <= 700, "the body is not buffered");
        }
        assert_eq!(events, vec![Err(false), Ok("Next".to_string())]);
    }

    #[tokio::test]
    async fn a_body_size_beyond_the_discard_limit_ends_the_stream() {
        let mut bytes = transform("Huge");
        bytes[42..50].copy_from_slice(&u64::MAX.to_be_bytes());
        bytes.extend(transform("Never"));
        let mut framer = Framer::new(DecoderConfig::default());
        feed(&mut framer, &bytes).await;
        assert_eq!(devices(&mut framer), vec![Err(true)]);
    }
}
