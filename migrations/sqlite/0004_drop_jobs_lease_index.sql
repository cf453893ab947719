-- The reaper reads every running job (it checks dead owners as well as
-- expired leases), which jobs_status (status, id) serves; jobs_lease was never
-- used and was rewritten by every heartbeat (lease_expires_at, once a second
-- per running job).
DROP INDEX IF EXISTS jobs_lease;
