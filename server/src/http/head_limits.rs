//! Request heads too large (docs/reliability.md, "Connections and slow
//! clients"): a request target longer than the URI limit is answered 414, a
//! header section larger than the header limit 431, both problem+json.
//!
//! These limits sit below hyper's own: a request target over 65,534 bytes
//! (414), more than 100 header fields, or a head over hyper's read buffer of
//! 417,792 bytes (431). hyper answers those itself, with an empty body that
//! [`super::conn::ProblemIo`] rewrites into problem+json.

use super::error::{problem, problem_response};
use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode, Uri};
use axum::middleware::Next;
use axum::response::Response;
use trackerr_api::problem::FieldError;

/// The limits of [`check`].
#[derive(Debug, Clone, Copy)]
pub struct HeadLimits {
    /// Longest request target, bytes.
    pub max_uri_bytes: usize,
    /// Largest header section, bytes.
    pub max_header_bytes: usize,
}

/// The length of the request target as sent (origin form: path and query).
fn uri_len(uri: &Uri) -> usize {
    let target = uri.path_and_query().map_or(0, |p| p.as_str().len());
    let authority = uri.authority().map_or(0, |a| a.as_str().len());
    let scheme = uri.scheme_str().map_or(0, |s| s.len() + 3);
    target + authority + scheme
}

/// The size of the header section: `name: value\r\n` per field.
fn headers_len(headers: &HeaderMap) -> usize {
    headers.iter().map(|(name, value)| name.as_str().len() + value.len() + 4).sum()
}

/// Middleware: 414 or 431 problem+json for heads over `limits`, naming the
/// field `uri` or `headers`.
pub async fn check(State(limits): State<HeadLimits>, request: Request, next: Next) -> Response {
    let uri = uri_len(request.uri());
    if uri > limits.max_uri_bytes {
        let message = format!("the request target is {uri} bytes; the limit is {}", limits.max_uri_bytes);
        return problem_response(&problem(
            StatusCode::URI_TOO_LONG,
            message.clone(),
            vec![FieldError::new("uri", message)],
        ));
    }
    let size = headers_len(request.headers());
    if size > limits.max_header_bytes {
        let largest = request.headers().iter().max_by_key(|(n, v)| n.as_str().len() + v.len()).map(|(n, _)| n.as_str());
        let message = format!(
            "the header fields are {size} bytes (the largest is {}); the limit is {}",
            largest.unwrap_or("none"),
            limits.max_header_bytes
        );
        let errors = vec![FieldError::new("headers", message.clone())];
        return problem_response(&problem(StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE, message, errors));
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    #[test]
    fn sizes_count_what_was_sent() {
        assert_eq!(uri_len(&"/a?b=1".parse().unwrap()), 6);
        assert_eq!(uri_len(&"http://h:1/a".parse().unwrap()), "http://h:1/a".len());
        let mut headers = HeaderMap::new();
        headers.insert("host", HeaderValue::from_static("x"));
        headers.append("cookie", HeaderValue::from_static("abc"));
        assert_eq!(headers_len(&headers), "host: x\r\n".len() + "cookie: abc\r\n".len());
    }
}
