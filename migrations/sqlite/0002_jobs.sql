-- trackerr schema, version 2: what the job queue needs beyond the `jobs` table of version 1.

-- Rows a job created outside its own (a stored session, model or tool), so
-- that a run interrupted after creating one (server killed, lease expired)
-- and re-run finds and reuses it instead of creating a second one: the
-- re-run's result then equals an uninterrupted run's.
CREATE TABLE job_outputs (
    job_id  INTEGER NOT NULL REFERENCES jobs (id),
    what    TEXT NOT NULL,                                -- 'session', 'model', 'tool'
    ref     TEXT NOT NULL,                                -- the created row's key (id or name)
    PRIMARY KEY (job_id, what)
);

-- The reaper's query: running jobs by lease expiry.
CREATE INDEX jobs_lease ON jobs (status, lease_expires_at);
