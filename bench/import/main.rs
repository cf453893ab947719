//! Import throughput of one file, phase by phase, as an upload runs them
//! (docs/performance.md, "Session upload"): the body streamed from the file
//! in 64 KiB reads through `import::parse_reader` (SHA-256 included), the
//! Table 1/2 statistics, the blob. Run it under `/usr/bin/time -v` for the
//! peak memory; `bench/import.sh` does both for generated files.
//!
//! ```text
//! cargo run --release -p trackerr-tests --example import_bench -- FORMAT FILE [TOOL]
//! ```
//! TOOL is a canonical body (`composite` by default).

use sha2::{Digest, Sha256};
use std::io::{BufRead, BufReader, Read};
use std::time::Instant;
use trackerr_server::import::{self, Limits, Options, ParsedSession};
use trackerr_server::services::sessions::{grid_stats, pose_stats};
use trackerr_server::store::frame_blob;

/// A reader that hashes what passes, as the upload's chunk reader does.
struct Hashing<R> {
    inner: R,
    hasher: Sha256,
}

impl<R: BufRead> Read for Hashing<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(out)?;
        self.hasher.update(&out[..n]);
        Ok(n)
    }
}

impl<R: BufRead> BufRead for Hashing<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }
    fn consume(&mut self, n: usize) {
        if let Ok(buf) = self.inner.fill_buf() {
            self.hasher.update(&buf[..n.min(buf.len())]);
        }
        self.inner.consume(n);
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [format, file, rest @ ..] = args.as_slice() else {
        eprintln!("usage: import_bench FORMAT FILE [TOOL]");
        std::process::exit(2);
    };
    let format: import::Format = format.parse().expect("format");
    let tool = trackerr_core::sim::reproduce::canonical_body(rest.first().map_or("composite", String::as_str))
        .expect("canonical body");
    let size = std::fs::metadata(file).expect("file").len() as f64;
    let limits = Limits { max_samples: usize::MAX };

    let start = Instant::now();
    let mut body = Hashing {
        inner: BufReader::with_capacity(64 << 10, std::fs::File::open(file).unwrap()),
        hasher: Sha256::new(),
    };
    let parsed = import::parse_reader(format, &mut body, Some(&tool), &Options::default(), &limits).expect("parse");
    let sha = hex::encode(body.hasher.finalize());
    let parse_s = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let (frames, blob) = match parsed {
        ParsedSession::Markers { frames, .. } => {
            grid_stats(&tool, &frames).expect("stats");
            let stats_s = start.elapsed().as_secs_f64();
            println!("stats: {stats_s:.3} s");
            (frames.len(), frame_blob::encode_grid(frames))
        }
        ParsedSession::Poses { frames, .. } => {
            pose_stats(&tool, &frames.times, &frames.poses).expect("stats");
            println!("stats: {:.3} s", start.elapsed().as_secs_f64());
            (
                frames.times.len(),
                frame_blob::encode_poses(&frames.times, frames.poses.iter().map(frame_blob::matrix_of)),
            )
        }
    };
    let total_s = parse_s + start.elapsed().as_secs_f64();
    println!("file: {file} ({:.1} MB, {format}), {frames} frames, sha256 {}…", size / 1e6, &sha[..12]);
    println!("parse + hash: {parse_s:.3} s = {:.0} MB/s", size / 1e6 / parse_s);
    println!("blob: {:.1} MB ({:.2} × the body)", blob.len() as f64 / 1e6, blob.len() as f64 / size);
    println!("parse + stats + blob: {total_s:.3} s = {:.0} MB/s", size / 1e6 / total_s);
}
