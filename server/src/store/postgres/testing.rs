//! Throwaway databases for the PostgreSQL tests (the backend conformance
//! suite here, the end-to-end tests of `trackerr-tests`): the cluster's URL comes
//! from `TRACKERR_TEST_POSTGRES_URL` (`scripts/postgres start` prints one);
//! every test creates its own database there (`t_<random>`), dropped when
//! its [`TestDb`] is. Without the variable the tests are skipped, unless
//! `TRACKERR_REQUIRE_POSTGRES=1` (CI), where they fail.

use sqlx::{AssertSqlSafe, Connection, PgConnection};

/// The variable naming the test cluster's maintenance database.
pub const URL_VAR: &str = "TRACKERR_TEST_POSTGRES_URL";

/// The variable that turns a skip into a failure.
pub const REQUIRE_VAR: &str = "TRACKERR_REQUIRE_POSTGRES";

/// A fresh, empty database of the test cluster, dropped with this value.
#[derive(Debug)]
pub struct TestDb {
    maintenance: String,
    name: String,
    /// The URL of the database.
    pub url: String,
}

/// A fresh database, or `None` (after printing why) when no cluster is configured.
///
/// # Panics
/// When no cluster is configured and [`REQUIRE_VAR`] is `1`, or the cluster refuses.
pub async fn fresh() -> Option<TestDb> {
    let Ok(maintenance) = std::env::var(URL_VAR) else {
        if std::env::var(REQUIRE_VAR).as_deref() == Ok("1") {
            panic!("{URL_VAR} unset but {REQUIRE_VAR}=1: start a cluster with scripts/postgres start");
        }
        eprintln!("skipped: {URL_VAR} unset");
        return None;
    };
    let name = format!("t_{:016x}", rand::random::<u64>());
    let mut conn = PgConnection::connect(&maintenance).await.unwrap_or_else(|e| panic!("{URL_VAR}: {e}"));
    sqlx::raw_sql(AssertSqlSafe(format!("CREATE DATABASE {name}"))).execute(&mut conn).await.expect("CREATE DATABASE");
    conn.close().await.ok();
    let url = with_database(&maintenance, &name);
    Some(TestDb { maintenance, name, url })
}

impl Drop for TestDb {
    fn drop(&mut self) {
        let (maintenance, name) = (self.maintenance.clone(), self.name.clone());
        // Drop runs inside the test's runtime: drop the database from a thread of its own.
        let dropped = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().ok()?;
            runtime.block_on(async move {
                let mut conn = PgConnection::connect(&maintenance).await.ok()?;
                sqlx::raw_sql(AssertSqlSafe(format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)")))
                    .execute(&mut conn)
                    .await
                    .ok()?;
                conn.close().await.ok()
            })
        })
        .join();
        if !matches!(dropped, Ok(Some(()))) {
            eprintln!("could not drop the test database {}", self.name);
        }
    }
}

/// `url` naming database `db` instead of its own (the query, e.g. `?host=/socket/dir`, is kept).
pub fn with_database(url: &str, db: &str) -> String {
    let (scheme, rest) = url.split_once("://").unwrap_or(("postgres", url));
    let (before_query, query) = match rest.split_once('?') {
        Some((a, q)) => (a, Some(q)),
        None => (rest, None),
    };
    let authority = before_query.split_once('/').map_or(before_query, |(a, _)| a);
    match query {
        Some(q) => format!("{scheme}://{authority}/{db}?{q}"),
        None => format!("{scheme}://{authority}/{db}"),
    }
}

/// Ends the lease of job `id` in the database at `url` (for the reaper's conformance test).
pub async fn expire_lease(url: &str, id: i64) {
    let mut conn = PgConnection::connect(url).await.unwrap();
    sqlx::query("UPDATE jobs SET lease_expires_at = '2000-01-01T00:00:00Z' WHERE id = $1")
        .bind(id)
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.ok();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::jobs::Caps;
    use crate::store::postgres::PgStore;
    use crate::store::{Backend, JobQueue, Store};
    use std::time::Duration;
    use trackerr_api::tracker::NewTracker;
    use trackerr_core::model::ErrorModel;

    #[test]
    fn urls_name_another_database() {
        let socket = "postgres://postgres@/postgres?host=/tmp/x";
        assert_eq!(with_database(socket, "t_1"), "postgres://postgres@/t_1?host=/tmp/x");
        assert_eq!(with_database("postgresql://u:p@h:5433/db", "t_1"), "postgresql://u:p@h:5433/t_1");
        assert_eq!(with_database("postgres://h", "t_1"), "postgres://h/t_1");
    }

    #[tokio::test]
    async fn lease_times_come_from_the_database_clock() {
        let Some(t) = fresh().await else { return };
        let db = PgStore::open(&t.url).await.unwrap();
        let caps = Caps { per_caller: 10, total: 10 };
        db.submit("pivot_calibration", &serde_json::json!({}), None, "t", caps).await.unwrap();
        let claimed = db.claim("w").await.unwrap().expect("a job");
        let (after, before): (bool, bool) = sqlx::query_as(
            "SELECT lease_expires_at > now() + interval '29 seconds', lease_expires_at < now() + interval '31 seconds' \
             FROM jobs WHERE id = $1",
        )
        .bind(claimed.id)
        .fetch_one(&db.pool)
        .await
        .unwrap();
        assert!(after && before, "the lease ends LEASE after the database's now");
        db.close().await;
    }

    /// Two instances on one database: a submission on one wakes the other's
    /// idle worker, an activation on one changes the other's generation.
    #[tokio::test]
    async fn instances_hear_each_other() {
        let Some(t) = fresh().await else { return };
        let a = PgStore::open(&t.url).await.unwrap();
        let b = std::sync::Arc::new(PgStore::open(&t.url).await.unwrap());
        let waiter = {
            let b = b.clone();
            tokio::spawn(async move {
                let start = std::time::Instant::now();
                b.wait_queued(Duration::from_secs(30)).await;
                start.elapsed()
            })
        };
        tokio::time::sleep(Duration::from_millis(50)).await;
        let caps = Caps { per_caller: 10, total: 10 };
        a.submit("k", &serde_json::json!({}), None, "t", caps).await.unwrap();
        let waited = tokio::time::timeout(Duration::from_secs(10), waiter).await.expect("woken").unwrap();
        assert!(waited < Duration::from_secs(30), "woken by the other instance's NOTIFY");

        a.create_tracker(&NewTracker { name: "trk".into(), ..NewTracker::default() }).await.unwrap();
        let generation = b.activation_generation();
        a.insert_model("trk", serde_json::json!({}), &ErrorModel::paper_table3(), true).await.unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while b.activation_generation() == generation {
            assert!(std::time::Instant::now() < deadline, "the other instance's generation never changed");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        a.close().await;
        b.close().await;
    }
}
