//! Requests through a TLS-terminating proxy (`--behind-proxy`;
//! docs/reliability.md, "TLS"): a plain-HTTP listener off loopback is
//! allowed only behind one, and then only what arrived at the proxy over
//! HTTPS is served.
//!
//! A request from a configured proxy address must carry
//! `X-Forwarded-Proto: https` or a `Forwarded` header with `proto=https`
//! (the proxy's own, last, element when there are several); one from a
//! loopback peer that is not a proxy is local and served; any other peer
//! went around the proxy. Both refusals are 403 problem+json naming the header or
//! the peer. Forwarded headers are believed from the configured proxies only.

use super::error::ApiError;
use axum::extract::{ConnectInfo, Request, State};
use axum::http::HeaderMap;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

/// The proxies whose forwarded headers are believed.
#[derive(Debug, Clone)]
pub struct Proxies(pub Arc<[IpAddr]>);

/// The protocol the proxy says the client used: the last `proto=` of
/// `Forwarded` (the element this proxy added), else the last value of `X-Forwarded-Proto`.
fn forwarded_proto(headers: &HeaderMap) -> Option<String> {
    let last = |name: &str| {
        headers.get_all(name).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(',')).last().map(str::trim)
    };
    if let Some(element) = last("forwarded") {
        return element
            .split(';')
            .filter_map(|pair| pair.split_once('='))
            .find(|(k, _)| k.trim().eq_ignore_ascii_case("proto"))
            .map(|(_, v)| v.trim().trim_matches('"').to_ascii_lowercase());
    }
    last("x-forwarded-proto").map(str::to_ascii_lowercase)
}

/// Why a request is refused, if it is.
fn refusal(proxies: &[IpAddr], peer: IpAddr, headers: &HeaderMap) -> Option<String> {
    let peer = peer.to_canonical();
    if proxies.iter().any(|p| p.to_canonical() == peer) {
        return match forwarded_proto(headers).as_deref() {
            Some("https") => None,
            Some(other) => Some(format!(
                "the proxy forwarded a request that arrived over {other:?}: only HTTPS is served; use an https:// URL"
            )),
            None => Some(
                "the proxy did not say how the request arrived: it must send X-Forwarded-Proto or Forwarded \
                 with proto=https"
                    .into(),
            ),
        };
    }
    if peer.is_loopback() {
        return None;
    }
    Some(format!(
        "requests from {peer} must come through the TLS proxy (this server trusts only the --behind-proxy addresses)"
    ))
}

/// The middleware (a no-op without `--behind-proxy`).
pub async fn require_https(State(proxies): State<Proxies>, request: Request, next: Next) -> Response {
    if proxies.0.is_empty() {
        return next.run(request).await;
    }
    let peer = request.extensions().get::<ConnectInfo<SocketAddr>>().map(|c| c.0.ip());
    let Some(peer) = peer else { return next.run(request).await };
    if let Some(why) = refusal(&proxies.0, peer, request.headers()) {
        return ApiError::Forbidden(why).into_response();
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(*k, HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn only_https_through_a_configured_proxy_is_served() {
        let proxy: IpAddr = "10.0.0.2".parse().unwrap();
        let proxies = [proxy];
        let https = headers(&[("x-forwarded-proto", "https")]);
        assert_eq!(refusal(&proxies, proxy, &https), None);
        assert_eq!(refusal(&proxies, "::ffff:10.0.0.2".parse().unwrap(), &https), None, "IPv4-mapped");
        let forwarded = headers(&[("forwarded", "for=1.2.3.4;proto=http, for=10.0.0.9;proto=\"https\"")]);
        assert_eq!(refusal(&proxies, proxy, &forwarded), None, "the last element is the proxy's");
        let spoofed = headers(&[("forwarded", "for=10.0.0.9;proto=https, for=1.2.3.4;proto=http")]);
        assert!(refusal(&proxies, proxy, &spoofed).unwrap().contains("\"http\""));
        assert!(refusal(&proxies, proxy, &headers(&[("x-forwarded-proto", "http")])).is_some());
        assert!(refusal(&proxies, proxy, &HeaderMap::new()).unwrap().contains("X-Forwarded-Proto"));
        // Around the proxy: refused whatever it claims; loopback is local.
        assert!(refusal(&proxies, "10.0.0.7".parse().unwrap(), &https).unwrap().contains("10.0.0.7"));
        assert_eq!(refusal(&proxies, "127.0.0.1".parse().unwrap(), &HeaderMap::new()), None);
    }
}
