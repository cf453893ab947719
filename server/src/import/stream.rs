//! A streamed upload body as a [`BufRead`] for the importers, on the blocking
//! thread that parses it: the HTTP handler forwards each chunk as it arrives
//! through a [`BodySender`] and a bounded channel, and [`ChunkReader`] lends
//! the chunks to the parser one by one. The sender hashes each chunk (SHA-256
//! of the whole body) before forwarding it, so the hash runs on the task that
//! receives the body, beside the parse rather than on its thread
//! (docs/performance.md, "Session upload"); the digest arrives with the end.
//! The body is never whole in memory for the formats that parse line by line
//! ([`parse_reader`]), and at most [`CHUNKS_AHEAD`] chunks wait in the
//! channel. [`read_full`] and [`drain`] serve the binary formats that read
//! such a body record by record.
//!
//! [`parse_reader`]: super::parse_reader

use super::ImportError;
use bytes::Bytes;
use sha2::{Digest, Sha256};
use std::io::{self, BufRead, Read};
use tokio::sync::mpsc;

/// Chunks the handler may forward ahead of the parser.
pub const CHUNKS_AHEAD: usize = 16;

/// One message of a streamed body.
#[derive(Debug)]
enum Chunk {
    /// The next bytes.
    Data(Bytes),
    /// The body is complete; its hex SHA-256. A channel closed without it is
    /// a body cut off (the client went away, or the upload was refused as
    /// too large).
    End(String),
}

/// The sending end: hashes each chunk, then forwards it.
#[derive(Debug)]
pub struct BodySender {
    tx: mpsc::Sender<Chunk>,
    hasher: Sha256,
}

/// The receiving end: a [`BufRead`] over the chunks (blocking; never call it
/// on an async worker).
#[derive(Debug)]
pub struct ChunkReader {
    rx: mpsc::Receiver<Chunk>,
    current: Bytes,
    pos: usize,
    /// The body's hex SHA-256, once its end has arrived.
    sha256: Option<String>,
}

/// A channel for one body: the handler's sender and the parser's reader.
pub fn channel() -> (BodySender, ChunkReader) {
    let (tx, rx) = mpsc::channel(CHUNKS_AHEAD);
    (BodySender { tx, hasher: Sha256::new() }, ChunkReader { rx, current: Bytes::new(), pos: 0, sha256: None })
}

impl BodySender {
    /// Hashes `bytes` and forwards them; `false` once the parser has stopped
    /// reading (the bytes are then dropped).
    pub async fn send(&mut self, bytes: Bytes) -> bool {
        let chunk = self.hashed(bytes);
        self.tx.send(chunk).await.is_ok()
    }

    /// Ends the body, handing the parser its digest.
    pub async fn end(self) {
        let (tx, end) = self.digest();
        let _ = tx.send(end).await;
    }

    /// [`Self::send`] from a thread that is not an async worker.
    pub fn blocking_send(&mut self, bytes: Bytes) -> bool {
        let chunk = self.hashed(bytes);
        self.tx.blocking_send(chunk).is_ok()
    }

    /// [`Self::end`] from a thread that is not an async worker.
    pub fn blocking_end(self) {
        let (tx, end) = self.digest();
        let _ = tx.blocking_send(end);
    }

    /// The message of `bytes`, once hashed: every forwarded byte passes here.
    fn hashed(&mut self, bytes: Bytes) -> Chunk {
        self.hasher.update(&bytes);
        Chunk::Data(bytes)
    }

    /// The channel and the end message, with the digest of what was hashed.
    fn digest(self) -> (mpsc::Sender<Chunk>, Chunk) {
        (self.tx, Chunk::End(hex::encode(self.hasher.finalize())))
    }
}

impl ChunkReader {
    /// Reads what the parser left (it may stop before the end) and returns
    /// the body's hex SHA-256.
    pub fn finish(mut self) -> io::Result<String> {
        skip_rest(&mut self)?;
        Ok(self.sha256.expect("a body read to its end has its digest"))
    }
}

impl BufRead for ChunkReader {
    fn fill_buf(&mut self) -> io::Result<&[u8]> {
        while self.pos == self.current.len() && self.sha256.is_none() {
            match self.rx.blocking_recv() {
                Some(Chunk::Data(bytes)) => (self.current, self.pos) = (bytes, 0),
                Some(Chunk::End(sha256)) => self.sha256 = Some(sha256),
                None => return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "the body was cut off")),
            }
        }
        Ok(&self.current[self.pos..])
    }

    fn consume(&mut self, amount: usize) {
        self.pos = (self.pos + amount).min(self.current.len());
    }
}

impl Read for ChunkReader {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let available = self.fill_buf()?;
        let n = available.len().min(out.len());
        out[..n].copy_from_slice(&available[..n]);
        self.consume(n);
        Ok(n)
    }
}

/// Reads until `buf` is full or the body ends; how many bytes were read.
pub(crate) fn read_full(reader: &mut impl BufRead, buf: &mut [u8]) -> Result<usize, ImportError> {
    let mut got = 0;
    while got < buf.len() {
        match reader.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(body_error(e)),
        }
    }
    Ok(got)
}

/// Reads the rest of the body; how many bytes it held.
pub(crate) fn drain(reader: &mut impl BufRead) -> Result<usize, ImportError> {
    skip_rest(reader).map_err(body_error)
}

/// Reads `reader` to its end without keeping the bytes; how many there were.
fn skip_rest(reader: &mut impl BufRead) -> io::Result<usize> {
    let mut n = 0usize;
    loop {
        let len = reader.fill_buf()?.len();
        if len == 0 {
            return Ok(n);
        }
        reader.consume(len);
        n = n.saturating_add(len);
    }
}

/// The 400 of a body that could not be read.
pub(crate) fn body_error(e: std::io::Error) -> ImportError {
    ImportError::malformed("body", format!("reading the body: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn send_all(mut tx: BodySender, parts: Vec<&'static [u8]>, end: bool) {
        std::thread::spawn(move || {
            for p in parts {
                assert!(tx.blocking_send(Bytes::from_static(p)));
            }
            if end {
                tx.blocking_end();
            }
        });
    }

    #[test]
    fn reads_every_chunk_and_hashes_the_whole_body() {
        let (tx, mut reader) = channel();
        send_all(tx, vec![b"ab", b"", b"cde"], true);
        let mut first = [0u8; 1];
        reader.read_exact(&mut first).unwrap();
        assert_eq!(&first, b"a");
        // The parser stops early: finish reads and hashes the rest.
        assert_eq!(reader.finish().unwrap(), crate::services::sessions::sha256_hex(b"abcde"));
    }

    #[test]
    fn a_body_without_its_end_is_an_error() {
        let (tx, mut reader) = channel();
        send_all(tx, vec![b"abc"], false);
        let mut all = Vec::new();
        let e = reader.read_to_end(&mut all).unwrap_err();
        assert_eq!((e.kind(), all.as_slice()), (io::ErrorKind::UnexpectedEof, &b"abc"[..]));
    }
}
