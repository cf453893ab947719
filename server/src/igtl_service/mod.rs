//! The OpenIGTLink service (`trackerr serve --igtl ADDRESS`): navigation
//! software (3D Slicer's OpenIGTLinkIF, PLUS, MITK) sends a tool's frames and
//! receives, for each, the corrected pose and the predicted error at the
//! tool's targets under the tracker's active model (README, "OpenIGTLink").
//!
//! * [`answer`]: one frame's answer, by the code of `/correct` and `/predict`;
//! * [`devices`]: device names to stored tools and reply names (`--igtl-map`);
//! * [`allow`]: the client addresses a non-loopback listener accepts;
//! * [`framer`]: messages out of a byte stream, with recovery;
//! * [`connection`]: one client of the server;
//! * [`proxy`]: the proxy between an upstream server and the clients (`--igtl-upstream`);
//! * [`status`]: the STATUS answers.
//!
//! The codec is [`crate::igtl`]. Off unless `--igtl` is given.

pub mod allow;
pub mod answer;
pub mod connection;
pub mod devices;
pub mod framer;
pub mod proxy;
pub mod status;

use crate::http::AppState;
use crate::igtl::DecoderConfig;
use allow::{AllowRule, admits};
use answer::Answerer;
use connection::{Limits, stopped};
use devices::{DeviceMap, Devices};
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;

/// The default OpenIGTLink port.
pub const DEFAULT_PORT: u16 = 18944;
/// Default refused messages per connection before it is closed.
pub const DEFAULT_MAX_ERRORS: u32 = 32;
/// Default clients connected at once.
pub const DEFAULT_MAX_CONNECTIONS: usize = 64;

/// The OpenIGTLink service's settings (`--igtl*`).
#[derive(Debug, Clone)]
pub struct IgtlConfig {
    /// Address to listen on (`--igtl`); port 0 picks a free port.
    pub bind: String,
    /// The server to relay and add to (`--igtl-upstream HOST:PORT`); none: answer clients' frames.
    pub upstream: Option<String>,
    /// Tracker whose active model answers (`--igtl-tracker`), unless a frame's metadata `tracker` names one.
    pub tracker: Option<String>,
    /// Device map entries (`--igtl-map`).
    pub devices: Vec<DeviceMap>,
    /// Listening on a non-loopback address is allowed (`--igtl-allow-remote`).
    pub allow_remote: bool,
    /// Non-loopback clients accepted (`--igtl-allow`).
    pub allow: Vec<AllowRule>,
    /// Every answer includes the STRING of `/predict`'s JSON (`--igtl-json`).
    pub json: bool,
    /// Refused messages after which a connection is closed (`--igtl-max-errors`).
    pub max_errors: u32,
    /// Clients connected at once; beyond, new ones are closed at once.
    pub max_connections: usize,
    /// Longest silence in the middle of a message before its connection is closed.
    pub partial_timeout: std::time::Duration,
    /// The codec's bounds.
    pub decoder: DecoderConfig,
}

impl IgtlConfig {
    /// The defaults, listening on `bind`.
    pub fn new(bind: impl Into<String>) -> Self {
        IgtlConfig {
            bind: bind.into(),
            upstream: None,
            tracker: None,
            devices: Vec::new(),
            allow_remote: false,
            allow: Vec::new(),
            json: false,
            max_errors: DEFAULT_MAX_ERRORS,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            partial_timeout: connection::DEFAULT_PARTIAL_TIMEOUT,
            decoder: DecoderConfig::default(),
        }
    }
}

/// A bound OpenIGTLink listener, ready to run.
pub struct Service {
    listener: TcpListener,
    local_addr: SocketAddr,
    config: IgtlConfig,
    devices: Devices,
}

impl Service {
    /// Checks the device map and binds. Refuses a non-loopback address
    /// without `--igtl-allow-remote` and at least one `--igtl-allow`: the
    /// protocol has no authentication.
    pub async fn bind(config: IgtlConfig) -> Result<Self, String> {
        let devices = Devices::new(&config.devices)?;
        let listener =
            TcpListener::bind(&config.bind).await.map_err(|e| format!("cannot listen on {}: {e}", config.bind))?;
        let local_addr = listener.local_addr().map_err(|e| format!("cannot listen on {}: {e}", config.bind))?;
        let allowed = config.allow_remote && !config.allow.is_empty();
        if !local_addr.ip().is_loopback() && !allowed {
            return Err(format!(
                "refusing to listen on {local_addr}: OpenIGTLink has no authentication, so a non-loopback \
                 listener needs --igtl-allow-remote and the client addresses in --igtl-allow ADDRESS[/PREFIX]"
            ));
        }
        Ok(Service { listener, local_addr, config, devices })
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// What the listener accepts, for the start-up message.
    pub fn describe(&self) -> String {
        let mode = match &self.config.upstream {
            Some(up) => format!("proxy of {up}"),
            None => "server".to_string(),
        };
        let clients = if self.local_addr.ip().is_loopback() {
            "loopback clients only".to_string()
        } else {
            let rules: Vec<String> = self.config.allow.iter().map(ToString::to_string).collect();
            format!("no authentication; clients from loopback and {}", rules.join(", "))
        };
        format!("OpenIGTLink {mode} on {} ({clients})", self.local_addr)
    }

    /// Checks that every tool of the device map is stored.
    pub async fn check_tools(&self, state: &AppState) -> Result<(), String> {
        for tool in self.devices.tools() {
            state.cache.tool(&state.db, tool).await.map_err(|e| format!("--igtl-map: {}", e.message()))?;
        }
        Ok(())
    }

    /// Accepts clients until shutdown.
    pub async fn run(self, state: AppState) {
        let Service { listener, config, devices, .. } = self;
        let mut shutdown = state.shutdown.clone();
        let answerer = Arc::new(Answerer::new(state.clone(), devices, config.tracker.clone(), config.json));
        let limits =
            Limits { decoder: config.decoder, max_errors: config.max_errors, partial_timeout: config.partial_timeout };
        let hub = config.upstream.clone().map(|up| proxy::Hub::start(up, answerer.clone(), limits, shutdown.clone()));
        let slots = Arc::new(Semaphore::new(config.max_connections.max(1)));
        loop {
            let (stream, peer) = tokio::select! {
                accepted = listener.accept() => match accepted {
                    Ok(pair) => pair,
                    Err(e) => {
                        tracing::warn!(error = %e, "OpenIGTLink accept failed");
                        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                        continue;
                    }
                },
                () = stopped(&mut shutdown) => return,
            };
            if !admits(&config.allow, peer.ip()) {
                tracing::warn!(%peer, "OpenIGTLink client refused: not in --igtl-allow");
                continue;
            }
            let Ok(slot) = slots.clone().try_acquire_owned() else {
                tracing::warn!(%peer, max = config.max_connections, "OpenIGTLink client refused: too many connections");
                continue;
            };
            let _ = stream.set_nodelay(true);
            let stop = shutdown.clone();
            let (answerer, hub) = (answerer.clone(), hub.clone());
            tokio::spawn(async move {
                match hub {
                    Some(hub) => hub.serve(stream, limits, stop).await,
                    None => connection::serve(stream, answerer, limits, stop).await,
                }
                drop(slot);
            });
        }
    }
}
