//! The real binary over TLS (docs/reliability.md, "TLS"): a handshake with a
//! certificate made here (a CA and a `localhost` leaf, rcgen), a token
//! accepted over it, plain HTTP on the TLS port answered 400 and closed, a
//! new certificate picked up on SIGHUP without dropping an open connection,
//! and a plain-HTTP listener off loopback refused at start.

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair};
use std::io::{Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;
use tokio_rustls::client::TlsStream;
use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName};
use tokio_rustls::rustls::{self, ClientConfig, RootCertStore};

/// A CA and a leaf for `localhost` and 127.0.0.1 it signed: (CA, leaf PEM, key PEM).
fn certificate(name: &str) -> (CertificateDer<'static>, String, String) {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name.push(DnType::CommonName, format!("trackerr test CA {name}"));
    let ca = ca.self_signed(&ca_key).unwrap();
    let leaf_key = KeyPair::generate().unwrap();
    let leaf = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()])
        .unwrap()
        .signed_by(&leaf_key, &ca, &ca_key)
        .unwrap();
    (ca.der().clone(), leaf.pem(), leaf_key.serialize_pem())
}

/// A client that trusts `ca` only.
fn client(ca: &CertificateDer<'static>) -> TlsConnector {
    let mut roots = RootCertStore::empty();
    roots.add(ca.clone()).unwrap();
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let config = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    TlsConnector::from(Arc::new(config))
}

async fn connect(connector: &TlsConnector, addr: &str) -> std::io::Result<TlsStream<TcpStream>> {
    let tcp = TcpStream::connect(addr).await?;
    connector.connect(ServerName::try_from("localhost").unwrap(), tcp).await
}

/// One request on `stream` (kept alive unless `close`): status and body.
async fn request(
    stream: &mut TlsStream<TcpStream>,
    addr: &str,
    path: &str,
    token: Option<&str>,
    close: bool,
) -> (u16, String) {
    let port = addr.rsplit(':').next().unwrap();
    let auth = token.map(|t| format!("authorization: Bearer {t}\r\n")).unwrap_or_default();
    let connection = if close { "close" } else { "keep-alive" };
    let head = format!("GET {path} HTTP/1.1\r\nhost: localhost:{port}\r\n{auth}connection: {connection}\r\n\r\n");
    stream.write_all(head.as_bytes()).await.unwrap();
    // Read the head, then exactly content-length bytes.
    let mut buf = Vec::new();
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        stream.read_exact(&mut byte).await.unwrap();
        buf.push(byte[0]);
    }
    let head = String::from_utf8(buf).unwrap();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    let length: usize = head
        .lines()
        .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-length: ").map(|v| v.trim().parse().unwrap()))
        .unwrap_or(0);
    let mut body = vec![0u8; length];
    stream.read_exact(&mut body).await.unwrap();
    (status, String::from_utf8(body).unwrap())
}

mod common;

use common::trackerr;

/// `trackerr serve ARGS` with TLS (info log on a pipe, read at the end); its `host:port`.
fn serve(args: &[&str]) -> (Child, String) {
    let mut child = common::spawn_serve(args, "info", Stdio::piped());
    let url = common::listening(&mut child);
    let addr = url.strip_prefix("https://").unwrap_or_else(|| panic!("not HTTPS: {url}")).to_string();
    (child, addr)
}

fn write_pair(dir: &Path, cert: &str, key: &str) {
    std::fs::write(dir.join("cert.pem"), cert).unwrap();
    std::fs::write(dir.join("key.pem"), key).unwrap();
}

#[tokio::test]
async fn https_with_a_token_plain_http_refused_and_a_certificate_reloaded_on_sighup() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    let (ca1, cert1, key1) = certificate("one");
    let (ca2, cert2, key2) = certificate("two");
    write_pair(dir.path(), &cert1, &key1);
    let out = trackerr()
        .args(["token", "create", "--scope", "reader", "--name", "nav", "--create", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert!(out.status.success());
    let token = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let cert = dir.path().join("cert.pem");
    let key = dir.path().join("key.pem");
    let (mut child, addr) = serve(&[
        "--bind",
        "127.0.0.1:0",
        "--db",
        db.to_str().unwrap(),
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ]);

    // HTTPS, and the token over it.
    let one = client(&ca1);
    let mut s = connect(&one, &addr).await.expect("TLS handshake with the first certificate");
    let version = s.get_ref().1.protocol_version().unwrap();
    assert!(matches!(version, rustls::ProtocolVersion::TLSv1_3 | rustls::ProtocolVersion::TLSv1_2), "{version:?}");
    let (status, body) = request(&mut s, &addr, "/healthz", None, false).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(request(&mut s, &addr, "/api/v1/trackers", None, false).await.0, 401);
    let (status, body) = request(&mut s, &addr, "/api/v1/trackers", Some(&token), false).await;
    assert_eq!((status, body.as_str()), (200, "[]"));

    // Plain HTTP on the TLS port: 400 problem+json, then closed.
    let mut plain = std::net::TcpStream::connect(&addr).unwrap();
    plain.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(plain, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut answer = String::new();
    plain.read_to_string(&mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 400 "), "{answer}");
    assert!(answer.contains("application/problem+json") && answer.contains("HTTPS only"), "{answer}");

    // A new certificate and SIGHUP: new connections get it, the open one goes on.
    let two = client(&ca2);
    assert!(connect(&two, &addr).await.is_err(), "the second CA is not trusted before the reload");
    write_pair(dir.path(), &cert2, &key2);
    assert!(Command::new("kill").args(["-HUP", &child.id().to_string()]).status().unwrap().success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut reloaded = loop {
        if let Ok(s) = connect(&two, &addr).await {
            break s;
        }
        assert!(Instant::now() < deadline, "the new certificate was not picked up after SIGHUP");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(request(&mut reloaded, &addr, "/healthz", None, true).await.0, 200);
    assert!(connect(&one, &addr).await.is_err(), "new connections no longer get the first certificate");
    assert_eq!(request(&mut s, &addr, "/healthz", None, true).await.0, 200, "the connection opened before the reload");

    // A reload that fails keeps the certificate in use.
    std::fs::write(&key, "not a key").unwrap();
    assert!(Command::new("kill").args(["-HUP", &child.id().to_string()]).status().unwrap().success());
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut after = connect(&two, &addr).await.expect("still the second certificate");
    assert_eq!(request(&mut after, &addr, "/healthz", None, true).await.0, 200);
    child.kill().unwrap();
    let mut log = String::new();
    child.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    child.wait().unwrap();
    assert!(log.contains("TLS certificate reloaded") && log.contains("not reloaded"), "{log}");
}

#[test]
fn plain_http_off_loopback_is_refused_and_half_a_tls_pair_too() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    let out = trackerr().args(["serve", "--bind", "0.0.0.0:0", "--create", "--db"]).arg(&db).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refusing to serve plain HTTP") && err.contains("--behind-proxy"), "{err}");
    let out = trackerr()
        .args(["serve", "--bind", "127.0.0.1:0", "--tls-cert", "c.pem", "--create", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tls-key"), "{}", String::from_utf8_lossy(&out.stderr));
    let (cert, key) = (dir.path().join("c.pem"), dir.path().join("k.pem"));
    std::fs::write(&cert, "garbage").unwrap();
    std::fs::write(&key, "garbage").unwrap();
    let out = trackerr()
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--create",
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
            "--db",
        ])
        .arg(&db)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("c.pem"), "{}", String::from_utf8_lossy(&out.stderr));
}
