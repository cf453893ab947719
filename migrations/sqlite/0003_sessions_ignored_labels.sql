-- Labels of an uploaded file (C3D) that match no marker of the session's tool
-- and were skipped: a JSON array of strings, returned as `ignored_labels`.
ALTER TABLE sessions ADD COLUMN ignored_labels TEXT NOT NULL DEFAULT '[]';
