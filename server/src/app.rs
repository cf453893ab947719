//! The application: built from a [`Config`] (listener bound first, so the
//! port is known even for port 0), then run until a shutdown future resolves.

use crate::config::Config;
use crate::http::{self, AppState};
use crate::store::{self, StoreError};
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::watch;

/// How long open connections may take to finish after shutdown starts.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Why the application could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartupError {
    /// The listen address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The configured address.
        addr: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The database could not be opened or migrated.
    #[error("cannot open the database {path}: {source}")]
    Store {
        /// The configured path.
        path: String,
        /// The cause.
        source: StoreError,
    },
    /// The TLS certificate or key cannot be used.
    #[error("cannot use the TLS certificate: {0}")]
    Tls(#[from] crate::http::tls::TlsError),
    /// Only one of `--tls-cert` and `--tls-key`.
    #[error("--tls-cert and --tls-key go together: give both, or neither")]
    TlsHalf,
    /// A non-loopback address with neither TLS nor a TLS proxy in front.
    #[error(
        "refusing to serve plain HTTP on {addr}: tokens and recordings would cross the network in clear; \
         give --tls-cert and --tls-key, or --behind-proxy ADDRESS when a TLS proxy at ADDRESS forwards to this \
         server (docs/deploy.md, \"HTTPS\")"
    )]
    PlainHttp {
        /// The bound address.
        addr: SocketAddr,
    },
    /// The OpenIGTLink service cannot start (its address, device map or allow-list).
    #[error("OpenIGTLink: {0}")]
    Igtl(String),
    /// A non-loopback address without any API token.
    #[error(
        "refusing to listen on {addr} without an API token: create one with \
         `trackerr token create --scope admin --name NAME --db {db}`"
    )]
    NoToken {
        /// The bound address.
        addr: SocketAddr,
        /// The database path.
        db: String,
    },
}

/// A built server, ready to run.
pub struct Application {
    listener: TcpListener,
    local_addr: SocketAddr,
    state: AppState,
    tls: Option<Arc<crate::http::tls::Tls>>,
    igtl: Option<crate::igtl_service::Service>,
    shutdown_tx: watch::Sender<bool>,
}

impl Application {
    /// Binds the listener, opens (after `PRAGMA integrity_check`) and migrates
    /// the database (inserting the builtin tools), and builds the state. On a
    /// non-loopback address it refuses to start without an unrevoked API token,
    /// and requires a token on `/api/v1` from then on (docs/reliability.md).
    pub async fn build(mut config: Config) -> Result<Self, StartupError> {
        let listener = TcpListener::bind(&config.bind)
            .await
            .map_err(|source| StartupError::Bind { addr: config.bind.clone(), source })?;
        let local_addr =
            listener.local_addr().map_err(|source| StartupError::Bind { addr: config.bind.clone(), source })?;
        config.local_addr = Some(local_addr);
        let tls = match (&config.tls_cert, &config.tls_key) {
            (Some(cert), Some(key)) => Some(crate::http::tls::Tls::load(cert, key)?),
            (None, None) => None,
            _ => return Err(StartupError::TlsHalf),
        };
        if !local_addr.ip().is_loopback() && tls.is_none() && config.behind_proxy.is_empty() {
            return Err(StartupError::PlainHttp { addr: local_addr });
        }
        let create = config.create || config.db_path == std::path::Path::new(crate::config::DEFAULT_DB);
        let db = store::open(&config.db_path, create)
            .await
            .map_err(|source| StartupError::Store { path: store::describe(&config.db_path), source })?;
        if !local_addr.ip().is_loopback() {
            let any = db
                .any_active_token()
                .await
                .map_err(|source| StartupError::Store { path: store::describe(&config.db_path), source })?;
            if !any {
                db.close().await;
                return Err(StartupError::NoToken { addr: local_addr, db: store::describe(&config.db_path) });
            }
            config.require_token = true;
        }
        let igtl = match config.igtl.clone() {
            Some(igtl) => Some(crate::igtl_service::Service::bind(igtl).await.map_err(StartupError::Igtl)?),
            None => None,
        };
        let (shutdown_tx, shutdown) = watch::channel(false);
        let state = AppState { db, config: Arc::new(config), cache: Arc::default(), shutdown };
        if let Some(igtl) = &igtl {
            igtl.check_tools(&state).await.map_err(StartupError::Igtl)?;
        }
        Ok(Self { listener, local_addr, state, tls, igtl, shutdown_tx })
    }

    /// The OpenIGTLink listener's address and what it accepts, when `--igtl` is on.
    pub fn igtl(&self) -> Option<(SocketAddr, String)> {
        self.igtl.as_ref().map(|s| (s.local_addr(), s.describe()))
    }

    /// The bound port.
    pub fn port(&self) -> u16 {
        self.local_addr.port()
    }

    /// `https://ADDR` with TLS, else `http://ADDR`.
    pub fn url(&self) -> String {
        let scheme = if self.tls.is_some() { "https" } else { "http" };
        format!("{scheme}://{}", self.local_addr)
    }

    /// The bound address (the real port when the configuration asked for 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The shared state (database, configuration, shutdown signal), e.g. to
    /// start background workers next to the server.
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until `shutdown` resolves, then stops accepting connections,
    /// flags [`AppState::shutdown`], lets open requests finish for at most
    /// [`SHUTDOWN_GRACE`] and closes the database.
    pub async fn run_until_stopped(self, shutdown: impl Future<Output = ()> + Send + 'static) -> std::io::Result<()> {
        let Self { listener, state, tls, igtl, shutdown_tx, .. } = self;
        if let Some(igtl) = igtl {
            tokio::spawn(igtl.run(state.clone()));
        }
        if let Some(tls) = &tls {
            tokio::spawn(crate::http::tls::reload_on_sighup(tls.clone(), state.shutdown.clone()));
        }
        let db = state.db.clone();
        let workers = if state.config.role.runs_jobs() { state.config.workers } else { 0 };
        let workers = crate::jobs::start(&state.db, workers, state.config.job_time_limit, &state.shutdown);
        let limits = http::conn::ConnLimits {
            header_read_timeout: state.config.header_read_timeout,
            max_per_address: state.config.max_connections_per_address.max(1),
        };
        let router = http::router(state);
        let (stopping_tx, mut stopping_rx) = watch::channel(false);
        let graceful = async move {
            shutdown.await;
            tracing::info!("shutting down");
            let _ = shutdown_tx.send(true);
            let _ = stopping_tx.send(true);
        };
        let server = async move {
            http::conn::serve(listener, router, limits, tls, graceful).await;
            Ok(())
        };
        let deadline = async move {
            let _ = stopping_rx.wait_for(|stopping| *stopping).await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        };
        let result = tokio::select! {
            result = server => result,
            () = deadline => {
                tracing::warn!("connections still open after {SHUTDOWN_GRACE:?}; closing them");
                Ok(())
            }
        };
        workers.join(crate::jobs::SHUTDOWN_WAIT).await;
        db.close().await;
        result
    }
}
