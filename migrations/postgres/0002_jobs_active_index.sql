-- The queue's hot statements (the claim, and the caps count of a submission)
-- look only at queued and running jobs, a few rows among every job ever run.
-- jobs_status (status, id) serves them only while the planner's statistics
-- are fresh: a burst of jobs finished since the last ANALYZE makes it walk
-- the primary key through every finished row instead (6 ms for 4000 rows in
-- bench/queue). This partial index holds the active jobs alone, in id order,
-- whatever the statistics say; heartbeats do not touch its columns.
CREATE INDEX jobs_active ON jobs (id) WHERE status IN ('queued', 'running');
