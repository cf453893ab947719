//! Import throughput of one file, phase by phase, as an upload runs them
//! (docs/performance.md, "Session upload"): the file sent in 64 KiB chunks
//! from a reader thread through the upload's own `BodySender` (which
//! computes the SHA-256, as the upload's receiving task does), channel and
//! `ChunkReader` to `import::parse_reader`, the Table 1/2 statistics, the
//! blob. Besides the wall times it prints the CPU time of the parsing
//! thread and of the reader thread (read + SHA-256), from
//! `/proc/thread-self/schedstat`. Run it under `/usr/bin/time -v` for the
//! peak memory; `bench/import.sh` does both for generated files.
//!
//! ```text
//! cargo run --release -p trackerr-tests --example import_bench -- FORMAT FILE [TOOL]
//! ```
//! TOOL is a canonical body (`composite` by default).

use bytes::Bytes;
use std::io::Read;
use std::time::Instant;
use trackerr_server::import::stream::{self, BodySender};
use trackerr_server::import::{self, Limits, Options, ParsedSession};
use trackerr_server::services::sessions::{grid_stats, pose_stats};
use trackerr_server::store::frame_blob;

/// Sends `file` in 64 KiB chunks, then the end, as the upload handler
/// forwards a body: from another thread, through the upload's own sender
/// (which hashes) and channel.
fn send_file(file: String, mut tx: BodySender) -> f64 {
    let mut f = std::fs::File::open(file).expect("file");
    loop {
        let mut chunk = vec![0u8; 64 << 10];
        let n = f.read(&mut chunk).expect("read");
        if n == 0 {
            break;
        }
        chunk.truncate(n);
        if !tx.blocking_send(Bytes::from(chunk)) {
            return thread_cpu_s();
        }
    }
    tx.blocking_end();
    thread_cpu_s()
}

/// CPU time of the calling thread so far, s (Linux's schedstat: its first
/// field is the time on a CPU in ns).
fn thread_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").expect("schedstat");
    stat.split_whitespace().next().and_then(|ns| ns.parse::<f64>().ok()).expect("schedstat's first field") / 1e9
}

/// The statistics computed four more times, each timed: this host's timings
/// vary from run to run, and the fastest is the cost of the code.
fn again(mut stats: impl FnMut()) -> String {
    let times: Vec<String> = (0..4)
        .map(|_| {
            let start = Instant::now();
            stats();
            format!("{:.3}", start.elapsed().as_secs_f64())
        })
        .collect();
    format!("{} s", times.join(", "))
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

    let (start, cpu_start) = (Instant::now(), thread_cpu_s());
    let (tx, mut body) = stream::channel();
    let sender = std::thread::spawn({
        let file = file.clone();
        move || send_file(file, tx)
    });
    let parsed = import::parse_reader(format, &mut body, Some(&tool), &Options::default(), &limits).expect("parse");
    let sha = body.finish().expect("body");
    let sender_cpu_s = sender.join().expect("sender");
    let (parse_s, parse_cpu_s) = (start.elapsed().as_secs_f64(), thread_cpu_s() - cpu_start);

    // The statistics, timed once as an upload runs them and then again;
    // the blob, timed apart from the repeats.
    let start = Instant::now();
    let (frames, stats_s, repeats, blob_start, blob) = match parsed {
        ParsedSession::Markers { frames, .. } => {
            grid_stats(&tool, &frames).expect("stats");
            let stats_s = start.elapsed().as_secs_f64();
            let repeats = again(|| drop(grid_stats(&tool, &frames)));
            let blob_start = Instant::now();
            (frames.len(), stats_s, repeats, blob_start, frame_blob::encode_grid(frames))
        }
        ParsedSession::Poses { frames, .. } => {
            pose_stats(&tool, &frames.times, &frames.poses).expect("stats");
            let stats_s = start.elapsed().as_secs_f64();
            let repeats = again(|| drop(pose_stats(&tool, &frames.times, &frames.poses)));
            let blob_start = Instant::now();
            let blob = frame_blob::encode_poses(&frames.times, frames.poses.iter().map(frame_blob::matrix_of));
            (frames.times.len(), stats_s, repeats, blob_start, blob)
        }
    };
    let total_s = parse_s + stats_s + blob_start.elapsed().as_secs_f64();
    println!("stats: {stats_s:.3} s, then {repeats}");
    println!("file: {file} ({:.1} MB, {format}), {frames} frames, sha256 {}…", size / 1e6, &sha[..12]);
    println!(
        "parse: {parse_s:.3} s = {:.0} MB/s; CPU: parsing thread {parse_cpu_s:.3} s, reader thread (read + SHA-256) {sender_cpu_s:.3} s",
        size / 1e6 / parse_s
    );
    println!("blob: {:.1} MB ({:.2} × the body)", blob.len() as f64 / 1e6, blob.len() as f64 / size);
    println!("parse + stats + blob: {total_s:.3} s = {:.0} MB/s", size / 1e6 / total_s);
}
