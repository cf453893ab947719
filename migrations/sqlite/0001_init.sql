-- trackerr schema, version 1: every table the project needs (docs/api.md).
-- Timestamps are RFC 3339 UTC text with milliseconds ("2026-12-13T19:49:34.123Z"),
-- written by the server, so they sort lexicographically. JSON columns hold
-- serde_json text. The SQL stays portable (no SQLite-only types) so that a
-- PostgreSQL store can follow with the same shapes.

-- One physical tracking system; owns error models.
CREATE TABLE trackers (
    name            TEXT PRIMARY KEY NOT NULL,           -- [A-Za-z0-9._-]{1,64}
    vendor          TEXT,
    model           TEXT,
    serial          TEXT,
    notes           TEXT,
    created_at      TEXT NOT NULL,
    active_model_id INTEGER REFERENCES models (id)        -- NULL until a model is activated
);

-- Rigid bodies. `json` is the tool JSON exactly as given (docs/api.md "Tools").
CREATE TABLE tools (
    name       TEXT PRIMARY KEY NOT NULL,
    json       TEXT NOT NULL,
    builtin    INTEGER NOT NULL DEFAULT 0 CHECK (builtin IN (0, 1)),  -- canonical bodies: read-only
    created_at TEXT NOT NULL
);

-- Uploaded or synthesised recordings of one tool on one tracker.
CREATE TABLE sessions (
    id            INTEGER PRIMARY KEY,
    tracker       TEXT NOT NULL REFERENCES trackers (name),
    tool          TEXT NOT NULL REFERENCES tools (name),
    kind          TEXT NOT NULL CHECK (kind IN ('markers', 'poses')),
    format        TEXT NOT NULL,                          -- json, csv-long, csv-wide, csv-poses, c3d, n3d, synthetic
    frame_count   INTEGER NOT NULL,
    marker_count  INTEGER NOT NULL,                       -- 0 for pose sessions
    frame_rate_hz REAL,
    seen_fraction REAL,                                   -- NULL for pose sessions
    sha256        TEXT NOT NULL,                          -- hex digest of the uploaded body
    marker_ids    TEXT NOT NULL DEFAULT '[]',             -- JSON array of marker ids, in column order
    stats         TEXT,                                   -- JSON, Table 1/2 statistics
    data          BLOB NOT NULL,                          -- the frames, stored whole
    created_at    TEXT NOT NULL
);
CREATE INDEX sessions_tracker ON sessions (tracker, id);

-- Versioned error models of a tracker (format of reference/table3-model.json).
CREATE TABLE models (
    id         INTEGER PRIMARY KEY,
    tracker    TEXT NOT NULL REFERENCES trackers (name),
    version    INTEGER NOT NULL,                          -- 1, 2, ... per tracker
    source     TEXT NOT NULL,                             -- JSON: how it was made (import, job id, ...)
    json       TEXT NOT NULL,                             -- the model JSON
    created_at TEXT NOT NULL,
    UNIQUE (tracker, version)
);

-- The job queue: workers claim queued rows with a lease extended by a heartbeat.
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,
    kind             TEXT NOT NULL,
    status           TEXT NOT NULL DEFAULT 'queued'
                     CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    params           TEXT NOT NULL,                       -- JSON
    progress         REAL NOT NULL DEFAULT 0,             -- 0..1
    stage            TEXT,
    result           TEXT,                                -- JSON, once succeeded
    error            TEXT,                                -- JSON {"title", "detail"}, once failed
    seed             INTEGER,
    attempts         INTEGER NOT NULL DEFAULT 0,
    lease_owner      TEXT,
    lease_expires_at TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0 CHECK (cancel_requested IN (0, 1)),
    created_at       TEXT NOT NULL,
    started_at       TEXT,
    finished_at      TEXT
);
CREATE INDEX jobs_status ON jobs (status, id);
CREATE INDEX jobs_kind ON jobs (kind, id);

-- API tokens (`trackerr token create`): only the hash is stored.
CREATE TABLE tokens (
    id           INTEGER PRIMARY KEY,
    name         TEXT NOT NULL,
    scope        TEXT NOT NULL CHECK (scope IN ('admin', 'lab', 'reader')),
    hash         TEXT NOT NULL UNIQUE,                    -- hex SHA-256 of the token
    created_at   TEXT NOT NULL,
    last_used_at TEXT,
    revoked_at   TEXT
);
