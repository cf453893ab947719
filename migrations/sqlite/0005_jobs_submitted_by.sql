-- Who queued each job, so that the queue can cap the queued + running jobs
-- of one caller (docs/reliability.md, "Job queue bounds"): `token:<sha-256 hex>` of
-- the bearer token, or `anonymous` on an open server. NULL for jobs queued
-- before this version (they count towards the server-wide cap only).
ALTER TABLE jobs ADD COLUMN submitted_by TEXT;
