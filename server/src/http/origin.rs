//! Host and Origin checks (docs/reliability.md, "Host and Origin"): every request must
//! name this server in its `Host` (against DNS rebinding), and a
//! state-changing request (anything but GET, HEAD, OPTIONS) that carries an
//! `Origin` must come from one of the same names (against cross-site
//! requests from a browser). Applies with and without tokens.
//!
//! Accepted names: for a loopback bind `127.0.0.1:PORT`, `localhost:PORT`
//! and `[::1]:PORT`; for a specific address that address with the port; for
//! an unspecified bind (`0.0.0.0`, `[::]`) any IP literal with the port (an
//! IP literal cannot be rebound to another server) and `localhost:PORT`;
//! plus every `--public-name` (`name` matches on any port, `name:port` only
//! on that port). A foreign `Host` is 421 problem+json, a missing or
//! malformed one 400; a foreign `Origin` (including `null`) is 403.

use super::error::ApiError;
use crate::config::Config;
use axum::extract::{Request, State};
use axum::http::{Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

/// The names under which this server may be addressed.
#[derive(Debug, Clone)]
pub struct Policy {
    /// The bound port.
    port: u16,
    /// The bound address, when one (not `0.0.0.0` / `[::]`).
    ip: Option<IpAddr>,
    /// Whether the bind was loopback (then `localhost` and `[::1]` are accepted).
    loopback: bool,
    /// Configured names: `(host, Some(port))` or `(host, None)` for any port.
    names: Vec<(String, Option<u16>)>,
    /// The port a `Host` without one means: 443 when clients use HTTPS (TLS
    /// or a TLS proxy), else 80.
    default_port: u16,
}

impl Policy {
    /// The policy of a server bound to `addr` with `public_names` (each
    /// `name` or `name:port`, case-insensitive).
    pub fn new(addr: SocketAddr, public_names: &[String]) -> Self {
        let names = public_names
            .iter()
            .map(|n| n.trim().to_ascii_lowercase())
            .filter(|n| !n.is_empty())
            .map(|n| match split_authority(&n) {
                Some((host, port)) => (host, port),
                None => (n, None),
            })
            .collect();
        let ip = addr.ip();
        Self {
            port: addr.port(),
            ip: (!ip.is_unspecified()).then_some(ip),
            loopback: ip.is_loopback(),
            names,
            default_port: 80,
        }
    }

    /// The policy of the configuration (`local_addr`, else `bind`, else `127.0.0.1:8080`).
    pub fn from_config(config: &Config) -> Self {
        let addr = config
            .local_addr
            .or_else(|| config.bind.parse().ok())
            .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 8080)));
        let https = config.tls_cert.is_some() || !config.behind_proxy.is_empty();
        Self { default_port: if https { 443 } else { 80 }, ..Self::new(addr, &config.public_names) }
    }

    /// Whether `authority` (`host[:port]`, the port defaulting to
    /// `default_port`) names this server.
    pub fn accepts(&self, authority: &str, default_port: u16) -> bool {
        let Some((host, port)) = split_authority(&authority.to_ascii_lowercase()) else { return false };
        let port = port.unwrap_or(default_port);
        if self.names.iter().any(|(h, p)| *h == host && p.is_none_or(|p| p == port)) {
            return true;
        }
        if port != self.port {
            return false;
        }
        let literal = host.trim_start_matches('[').trim_end_matches(']').parse::<IpAddr>().ok();
        let localhost = host == "localhost";
        match self.ip {
            None => localhost || literal.is_some(),
            Some(ip) if self.loopback => localhost || literal.is_some_and(|l| l == ip || l.is_loopback()),
            Some(ip) => literal == Some(ip),
        }
    }
}

/// `host[:port]` split into the host (IPv6 in brackets) and the port; `None`
/// when it does not parse.
fn split_authority(authority: &str) -> Option<(String, Option<u16>)> {
    if authority.is_empty() || authority.contains(['/', '@', ' ']) {
        return None;
    }
    if let Some(rest) = authority.strip_prefix('[') {
        let (inside, after) = rest.split_once(']')?;
        inside.parse::<std::net::Ipv6Addr>().ok()?;
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?.parse().ok()?),
        };
        return Some((format!("[{inside}]"), port));
    }
    match authority.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && !host.contains(':') => {
            Some((host.to_string(), Some(port.parse().ok()?)))
        }
        Some(_) => None,
        None => Some((authority.to_string(), None)),
    }
}

/// The middleware: 400 without a usable `Host`, 421 for a foreign one, 403
/// for a state-changing request with a foreign `Origin`.
pub async fn check(State(policy): State<Arc<Policy>>, request: Request, next: Next) -> Response {
    let host = request
        .headers()
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .map(str::to_string)
        .or_else(|| request.uri().authority().map(|a| a.to_string()));
    let Some(host) = host else {
        return ApiError::BadRequest("the request has no Host header".into()).into_response();
    };
    if !policy.accepts(&host, policy.default_port) {
        return ApiError::Misdirected(format!(
            "this server does not answer for host {host:?}: use its address or a name given with --public-name"
        ))
        .into_response();
    }
    let safe = matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if !safe && let Some(origin) = request.headers().get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        let allowed = match origin.split_once("://") {
            Some(("http", authority)) => policy.accepts(authority, 80),
            Some(("https", authority)) => policy.accepts(authority, 443),
            _ => false,
        };
        if !allowed {
            return ApiError::Forbidden(format!(
                "cross-origin {} refused: origin {origin:?} is not this server",
                request.method()
            ))
            .into_response();
        }
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_bind_accepts_its_names_only() {
        let p = Policy::new("127.0.0.1:8080".parse().unwrap(), &[]);
        for ok in ["127.0.0.1:8080", "localhost:8080", "LOCALHOST:8080", "[::1]:8080"] {
            assert!(p.accepts(ok, 80), "{ok}");
        }
        for bad in ["attacker.example:8080", "attacker.example", "127.0.0.1:8081", "127.0.0.1", "10.0.0.1:8080", ""] {
            assert!(!p.accepts(bad, 80), "{bad}");
        }
    }

    #[test]
    fn public_names_with_and_without_port() {
        let names = ["Trackerr.Example.org".to_string(), "lab.example:9000".to_string()];
        let p = Policy::new("0.0.0.0:8080".parse().unwrap(), &names);
        assert!(p.accepts("trackerr.example.org", 443));
        assert!(p.accepts("trackerr.example.org:8080", 80));
        assert!(p.accepts("lab.example:9000", 80));
        assert!(!p.accepts("lab.example:8080", 80));
        assert!(p.accepts("192.168.1.7:8080", 80), "an IP literal cannot be rebound");
        assert!(!p.accepts("evil.example:8080", 80));
    }

    #[test]
    fn specific_address_accepts_itself() {
        let p = Policy::new("192.168.1.7:8080".parse().unwrap(), &[]);
        assert!(p.accepts("192.168.1.7:8080", 80));
        assert!(!p.accepts("192.168.1.8:8080", 80));
        assert!(!p.accepts("localhost:8080", 80));
    }
}
