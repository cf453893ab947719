//! Slow request bodies (docs/reliability.md, "Connections and slow clients"):
//! every request body is wrapped so that its stream fails with a [`SlowBody`]
//! error when no byte arrived for the idle limit, or when, after a grace
//! period of waiting, the average rate is below the minimum. Only time spent
//! waiting for the client counts, not time the handler spends between reads.
//!
//! [`enforce`] then answers 408 problem+json (`Connection: close`) whatever
//! error answer the handler made of the failed body. Handlers can recognise
//! the error themselves with [`SlowBody::find`].

use super::error::{problem, problem_response};
use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Body as _, Frame, SizeHint};
use std::pin::Pin;
use std::sync::{Arc, OnceLock};
use std::task::{Context, Poll, ready};
use std::time::Duration;
use tokio::time::{Instant, Sleep};
use trackerr_api::problem::FieldError;

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// The limits of request bodies.
#[derive(Debug, Clone, Copy)]
pub struct BodyRate {
    /// Longest wait for the next byte.
    pub idle_timeout: Duration,
    /// Slowest average rate accepted once `grace` of waiting has passed, bytes/s (0: none).
    pub min_rate: u64,
    /// Waiting time before `min_rate` applies.
    pub grace: Duration,
}

/// Why a request body was cut off: the error its stream ends with.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SlowBody {
    /// No byte arrived for the idle limit.
    #[error("no byte of the request body arrived for {} s", .0.as_secs_f64())]
    Idle(Duration),
    /// The average rate fell below the minimum, bytes/s.
    #[error("request body slower than {0} bytes/s")]
    TooSlow(u64),
}

impl SlowBody {
    /// The [`SlowBody`] in `error` or its chain of sources (e.g. inside the
    /// `axum::Error` a body stream returns).
    pub fn find<'a>(error: &'a (dyn std::error::Error + 'static)) -> Option<&'a SlowBody> {
        let mut next = Some(error);
        while let Some(e) = next {
            if let Some(slow) = e.downcast_ref::<SlowBody>() {
                return Some(slow);
            }
            next = e.source();
        }
        None
    }
}

/// A request body under [`BodyRate`] limits; the first failure is also
/// recorded in `tripped` for [`enforce`].
pub struct RateBody {
    inner: Body,
    limits: BodyRate,
    tripped: Arc<OnceLock<SlowBody>>,
    bytes: u64,
    waited: Duration,
    waiting_since: Option<Instant>,
    idle: Option<Pin<Box<Sleep>>>,
}

impl RateBody {
    /// Wraps `inner`.
    pub fn new(inner: Body, limits: BodyRate, tripped: Arc<OnceLock<SlowBody>>) -> Self {
        Self { inner, limits, tripped, bytes: 0, waited: Duration::ZERO, waiting_since: None, idle: None }
    }

    fn fail(&mut self, why: SlowBody) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        let _ = self.tripped.set(why.clone());
        Poll::Ready(Some(Err(Box::new(why))))
    }

    fn too_slow(&self) -> bool {
        self.limits.min_rate > 0
            && self.waited >= self.limits.grace
            && (self.bytes as f64) < self.limits.min_rate as f64 * self.waited.as_secs_f64()
    }
}

impl http_body::Body for RateBody {
    type Data = Bytes;
    type Error = BoxError;

    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        let this = &mut *self;
        if let Some(why) = this.tripped.get() {
            return Poll::Ready(Some(Err(Box::new(why.clone()))));
        }
        let now = Instant::now();
        let since = *this.waiting_since.get_or_insert(now);
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(frame) => {
                this.waited += now - since;
                this.waiting_since = None;
                let frame = match frame {
                    Some(Ok(frame)) => frame,
                    Some(Err(e)) => return Poll::Ready(Some(Err(e.into()))),
                    None => return Poll::Ready(None),
                };
                if let Some(data) = frame.data_ref() {
                    this.bytes += data.len() as u64;
                }
                if this.too_slow() {
                    return this.fail(SlowBody::TooSlow(this.limits.min_rate));
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Pending => {
                let deadline = since + this.limits.idle_timeout;
                let idle = this.idle.get_or_insert_with(|| Box::pin(tokio::time::sleep_until(deadline)));
                if idle.deadline() != deadline {
                    idle.as_mut().reset(deadline);
                }
                ready!(idle.as_mut().poll(cx));
                let limit = this.limits.idle_timeout;
                this.fail(SlowBody::Idle(limit))
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// Middleware: puts every request body under `limits`, and answers 408
/// problem+json (naming the field `body`, `Connection: close`) when the
/// handler's error answer came from a body cut off here.
pub async fn enforce(State(limits): State<BodyRate>, request: Request, next: Next) -> Response {
    if request.body().is_end_stream() {
        return next.run(request).await;
    }
    let tripped = Arc::new(OnceLock::new());
    let request = request.map(|body| Body::new(RateBody::new(body, limits, tripped.clone())));
    let response = next.run(request).await;
    let Some(why) = tripped.get() else { return response };
    if !(response.status().is_client_error() || response.status().is_server_error()) {
        return response;
    }
    super::metrics::slow_body(matches!(why, SlowBody::Idle(_)));
    let message = why.to_string();
    let mut out = problem_response(&problem(
        StatusCode::REQUEST_TIMEOUT,
        message.clone(),
        vec![FieldError::new("body", message)],
    ));
    out.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::to_bytes;
    use futures::StreamExt;

    fn limits(idle_ms: u64, min_rate: u64, grace_ms: u64) -> BodyRate {
        BodyRate { idle_timeout: Duration::from_millis(idle_ms), min_rate, grace: Duration::from_millis(grace_ms) }
    }

    /// A body sending `chunks` bytes, one each `every`.
    fn trickle(chunks: usize, every: Duration) -> Body {
        let stream = futures::stream::iter(0..chunks).then(move |_| async move {
            tokio::time::sleep(every).await;
            Ok::<_, std::io::Error>(Bytes::from_static(b"x"))
        });
        Body::from_stream(stream)
    }

    async fn read(body: Body, limits: BodyRate) -> Result<Bytes, axum::Error> {
        to_bytes(Body::new(RateBody::new(body, limits, Arc::default())), usize::MAX).await
    }

    // Real (short) times: the tokio feature that pauses the clock is not built here.

    #[tokio::test]
    async fn a_stalled_body_fails_after_the_idle_limit() {
        let start = std::time::Instant::now();
        let err = read(trickle(3, Duration::from_millis(600)), limits(200, 0, 0)).await.unwrap_err();
        assert_eq!(SlowBody::find(&err), Some(&SlowBody::Idle(Duration::from_millis(200))));
        assert!(err.to_string().contains("no byte of the request body arrived for 0.2 s"), "{err}");
        let took = start.elapsed();
        assert!(took >= Duration::from_millis(200) && took < Duration::from_millis(600), "{took:?}");
    }

    #[tokio::test]
    async fn a_trickle_fails_below_the_minimum_rate_after_the_grace() {
        // 1 byte per 20 ms = 50 bytes/s, never idle for 200 ms, under the minimum of 100.
        let err = read(trickle(100, Duration::from_millis(20)), limits(200, 100, 300)).await.unwrap_err();
        assert_eq!(SlowBody::find(&err), Some(&SlowBody::TooSlow(100)));
        assert_eq!(err.to_string(), "request body slower than 100 bytes/s");
    }

    #[tokio::test]
    async fn steady_bodies_and_slow_handlers_pass() {
        // 1 byte per 10 ms = 100 bytes/s (less on a loaded machine), above the minimum of 10.
        let body = read(trickle(30, Duration::from_millis(10)), limits(1_000, 10, 100)).await.unwrap();
        assert_eq!(body.len(), 30);
        // A handler pausing between reads longer than the idle limit is not the client's fault.
        let mut body =
            Body::new(RateBody::new(Body::from("abcdef"), limits(10, 1_000_000, 0), Arc::default())).into_data_stream();
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(body.next().await.unwrap().unwrap(), "abcdef");
        assert!(body.next().await.is_none());
    }
}
