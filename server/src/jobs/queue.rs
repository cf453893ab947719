//! Lease owners and the reaper.
//!
//! A lease owner is `<host>/<pid>/<nonce>/w<k>`: worker `k` of one server
//! process. The reaper re-queues running jobs whose lease expired
//! ([`crate::store::jobs::reap`]), at start-up and every [`REAP_EVERY`].
//! At start-up it also re-queues at once the jobs leased by a process of this
//! host that no longer exists (`/proc/<pid>` gone, Linux), so that a server
//! restarted after a crash or `kill -9` resumes its jobs without waiting for
//! their leases to run out. Anything it cannot prove dead waits for the lease.

use crate::store::{self, Db};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::watch;

/// How often the reaper runs after the start-up pass.
pub const REAP_EVERY: Duration = Duration::from_secs(10);

/// One server process's identity in lease owners.
#[derive(Debug, Clone)]
pub struct Instance {
    id: Arc<str>,
}

impl Instance {
    /// This process: host name, pid and a nonce (distinguishes two servers
    /// started in one process, as the tests do).
    pub fn new() -> Self {
        let nonce = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        Self { id: format!("{}/{}/{nonce:x}", host_name(), std::process::id()).into() }
    }

    /// `<host>/<pid>/<nonce>`.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The lease owner of worker `k`.
    pub fn owner(&self, k: usize) -> String {
        format!("{}/w{k}", self.id)
    }
}

impl Default for Instance {
    fn default() -> Self {
        Self::new()
    }
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().replace('/', "_"))
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// Whether `owner` names a process of this host that is gone. `false` when
/// that cannot be told (another host, no `/proc`, this very process).
pub fn owner_is_dead(owner: &str) -> bool {
    let mut parts = owner.split('/');
    let (Some(host), Some(pid)) = (parts.next(), parts.next().and_then(|p| p.parse::<u32>().ok())) else {
        return false;
    };
    if host != host_name() || pid == std::process::id() || !Path::new("/proc/self").exists() {
        return false;
    }
    !Path::new(&format!("/proc/{pid}")).exists()
}

/// One reaper pass: expired leases, and with `check_dead` the leases of dead
/// local processes. Returns the ids re-queued.
pub async fn reap_once(db: &Db, check_dead: bool) -> Result<Vec<i64>, store::StoreError> {
    let dead: Vec<String> = if check_dead {
        db.lease_owners().await?.into_iter().filter(|o| owner_is_dead(o)).collect()
    } else {
        Vec::new()
    };
    db.reap(&dead).await
}

/// The reaper task: a pass at start-up (with the dead-process check), then
/// every [`REAP_EVERY`], until shutdown.
pub async fn reaper(db: Db, mut shutdown: watch::Receiver<bool>) {
    let mut first = true;
    loop {
        match reap_once(&db, first).await {
            Ok(ids) if !ids.is_empty() => {
                tracing::info!(jobs = ?ids, "re-queued interrupted jobs");
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "job reaper failed"),
        }
        first = false;
        tokio::select! {
            () = tokio::time::sleep(REAP_EVERY) => {}
            _ = shutdown.wait_for(|s| *s) => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners() {
        let me = Instance::new();
        assert!(me.owner(3).ends_with("/w3"));
        assert!(!owner_is_dead(&me.owner(0)), "this process is alive");
        assert!(!owner_is_dead("other-host.invalid/1/0/w0"));
        assert!(!owner_is_dead("garbage"));
        if Path::new("/proc/self").exists() {
            // pid_max is at most 2^22 on Linux: this pid cannot exist.
            assert!(owner_is_dead(&format!("{}/{}/0/w0", host_name(), (1u32 << 22) + 7)));
        }
    }
}
