//! Bearer-token authentication and scopes (docs/reliability.md).
//!
//! While no unrevoked token exists the API is open on a loopback address (a
//! fresh install); on any other address a token is always required. Once one exists, every `/api/v1` route except
//! `/api/v1/openapi.json` needs `Authorization: Bearer <token>`: 401 without
//! or with an unknown/revoked token, 403 when the token's scope does not
//! include the route's. The token list is cached for [`CACHE_TTL`], so a
//! revocation (or a first token) takes effect within that time.
//!
//! Every request that passes gets a [`Caller`] in its extensions: which token
//! (if any) let it in, and a handle on the cached list, so that a long-lived
//! response (a job event stream) can re-check it while it runs
//! ([`Caller::still_allowed`]) and the job queue can count work per caller
//! ([`Caller::key`]).

use super::API_BASE;
use super::error::ApiError;
use crate::store::Db;
use crate::store::tokens::{ActiveToken, Scope};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::collections::HashSet;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

/// How long the token list is cached.
pub use crate::services::tokens::CACHE_TTL;

/// The auth middleware's state: the database and the cached token list.
pub struct Auth {
    db: Db,
    always: bool,
    cache: RwLock<Option<(Instant, Arc<Vec<ActiveToken>>)>>,
    refresh: tokio::sync::Mutex<()>,
    /// Digests used since the last refresh whose `last_used_at` was already written.
    touched: Mutex<HashSet<[u8; 32]>>,
}

impl Auth {
    /// A fresh state over `db` (nothing cached yet); `always`: a token is
    /// required even while none exists (a server on a non-loopback address).
    pub fn new(db: Db, always: bool) -> Arc<Self> {
        Arc::new(Self {
            db,
            always,
            cache: RwLock::new(None),
            refresh: tokio::sync::Mutex::new(()),
            touched: Mutex::default(),
        })
    }

    fn cached(&self) -> Option<Arc<Vec<ActiveToken>>> {
        let guard = self.cache.read().unwrap_or_else(|e| e.into_inner());
        guard.as_ref().filter(|(at, _)| at.elapsed() < CACHE_TTL).map(|(_, t)| t.clone())
    }

    /// The unrevoked tokens, at most [`CACHE_TTL`] old.
    async fn tokens(&self) -> Result<Arc<Vec<ActiveToken>>, ApiError> {
        if let Some(t) = self.cached() {
            return Ok(t);
        }
        let _one = self.refresh.lock().await;
        if let Some(t) = self.cached() {
            return Ok(t);
        }
        let fresh = Arc::new(self.db.active_tokens().await.map_err(ApiError::from)?);
        *self.cache.write().unwrap_or_else(|e| e.into_inner()) = Some((Instant::now(), fresh.clone()));
        self.touched.lock().unwrap_or_else(|e| e.into_inner()).clear();
        Ok(fresh)
    }

    /// Writes `last_used_at` in the background, at most once per token and cache period.
    fn touch(&self, digest: [u8; 32]) {
        if !self.touched.lock().unwrap_or_else(|e| e.into_inner()).insert(digest) {
            return;
        }
        let db = self.db.clone();
        tokio::spawn(async move {
            if let Err(e) = db.touch_token(&digest).await {
                tracing::warn!(error = %e, "cannot record token use");
            }
        });
    }
}

/// Who made a request, as the middleware let it in: the digest of its
/// bearer token, or none on an open server (no token exists yet).
#[derive(Clone)]
pub struct Caller {
    auth: Arc<Auth>,
    digest: Option<[u8; 32]>,
}

/// The [`Caller::key`] of every request on an open server: anonymous callers
/// share one bucket (the server does not see client addresses).
pub const ANONYMOUS: &str = "anonymous";

impl Caller {
    /// A stable name of the caller for per-caller limits: `token:<sha-256 hex>`
    /// for a token (the digest the token list stores, never the secret), or
    /// [`ANONYMOUS`].
    pub fn key(&self) -> String {
        match &self.digest {
            Some(d) => format!("token:{}", d.iter().map(|b| format!("{b:02x}")).collect::<String>()),
            None => ANONYMOUS.to_string(),
        }
    }

    /// Whether the request would still be let in now, by the token list at
    /// most [`CACHE_TTL`] old: its token is not revoked, or (no token) the
    /// server is still open. `false` when the list cannot be read.
    pub async fn still_allowed(&self) -> bool {
        let Ok(active) = self.auth.tokens().await else {
            return false;
        };
        match &self.digest {
            Some(d) => {
                active.iter().fold(false, |found, t| crate::services::tokens::digests_equal(&t.digest, d) | found)
            }
            None => active.is_empty() && !self.auth.always,
        }
    }
}

impl std::fmt::Debug for Caller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Caller").field("key", &self.key()).finish()
    }
}

/// The scope a request needs: GET/HEAD/OPTIONS and the real-time services
/// (`POST /predict`, `POST /trackers/{t}/correct`) need `reader`; `DELETE`
/// needs `admin`; every other write needs `lab`.
pub fn required_scope(method: &Method, api_path: &str) -> Scope {
    if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
        return Scope::Reader;
    }
    if *method == Method::DELETE {
        return Scope::Admin;
    }
    let segments: Vec<&str> = api_path.trim_matches('/').split('/').collect();
    match (method, segments.as_slice()) {
        (&Method::POST, ["predict"]) | (&Method::POST, ["trackers", _, "correct"]) => Scope::Reader,
        _ => Scope::Lab,
    }
}

fn unauthorized(detail: &str) -> Response {
    let mut response = ApiError::Unauthorized(detail.to_string()).into_response();
    response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"trackerr\""));
    response
}

/// The middleware: see the module documentation.
pub async fn require(State(auth): State<Arc<Auth>>, mut request: Request, next: Next) -> Response {
    let path = request.uri().path();
    let Some(api_path) = path.strip_prefix(API_BASE).filter(|p| p.is_empty() || p.starts_with('/')) else {
        return next.run(request).await;
    };
    if api_path == "/openapi.json" {
        return next.run(request).await;
    }
    let active = match auth.tokens().await {
        Ok(t) => t,
        Err(e) => return e.into_response(),
    };
    if active.is_empty() && !auth.always {
        request.extensions_mut().insert(Caller { auth: auth.clone(), digest: None });
        return next.run(request).await;
    }
    let needed = required_scope(request.method(), api_path);
    let presented = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, token)| token.trim());
    let Some(presented) = presented.filter(|t| !t.is_empty()) else {
        return unauthorized("this server requires `Authorization: Bearer <token>`");
    };
    let digest = crate::services::tokens::digest(presented);
    // Every entry is compared (constant time each), so timing does not reveal which matched.
    let mut scope = None;
    for t in active.iter() {
        if crate::services::tokens::digests_equal(&t.digest, &digest) {
            scope = Some(t.scope);
        }
    }
    let Some(scope) = scope else {
        return unauthorized("unknown or revoked token");
    };
    auth.touch(digest);
    if !scope.allows(needed) {
        return ApiError::Forbidden(format!(
            "a {scope} token may not {} {path}: it needs the {needed} scope",
            request.method()
        ))
        .into_response();
    }
    request.extensions_mut().insert(Caller { auth: auth.clone(), digest: Some(digest) });
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_of_routes() {
        assert_eq!(required_scope(&Method::GET, "/trackers"), Scope::Reader);
        assert_eq!(required_scope(&Method::POST, "/predict"), Scope::Reader);
        assert_eq!(required_scope(&Method::POST, "/trackers/t1/correct"), Scope::Reader);
        assert_eq!(required_scope(&Method::POST, "/trackers"), Scope::Lab);
        assert_eq!(required_scope(&Method::POST, "/trackers/t1/sessions"), Scope::Lab);
        assert_eq!(required_scope(&Method::PUT, "/trackers/t1/active-model"), Scope::Lab);
        assert_eq!(required_scope(&Method::POST, "/jobs/3/cancel"), Scope::Lab);
        assert_eq!(required_scope(&Method::DELETE, "/sessions/3"), Scope::Admin);
    }
}
