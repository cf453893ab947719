-- The frames of a session in chunks of at most 4 MiB (`seq` 0, 1, …, in
-- order; concatenated they are the frame blob of server/src/store/frame_blob.rs),
-- instead of one `sessions.data` value: SQLite copies a bound value and builds
-- its record before writing, so one 140 MB value cost two more copies of the
-- frames while a session was stored (docs/performance.md, "Session upload").
CREATE TABLE session_chunks (
    session_id INTEGER NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    seq        INTEGER NOT NULL,
    bytes      BLOB NOT NULL,
    PRIMARY KEY (session_id, seq)
);
INSERT INTO session_chunks (session_id, seq, bytes) SELECT id, 0, data FROM sessions;
ALTER TABLE sessions DROP COLUMN data;
