-- PostgreSQL twin of ../0001_meshes_and_jobs.sql (same tables, columns and indexes; kept in step by
-- store::db's migration-pairing test).

-- Meshes and the durable job queue. Kept to portable SQL (TEXT, BIGINT, DOUBLE PRECISION,
-- BOOLEAN as 0/1 integers) so that a PostgreSQL migration set can mirror it line for line.
-- Times are BIGINT milliseconds since the Unix epoch (UTC): comparable in both databases
-- without relying on either one's date functions.

CREATE TABLE meshes (
    id          TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL,
    name        TEXT,
    format      TEXT NOT NULL,
    sha256      TEXT NOT NULL,
    bytes       BIGINT NOT NULL,
    units       TEXT NOT NULL,
    -- The mesh report of SPEC 1.1 as JSON (mm after unit conversion).
    report      TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    UNIQUE (tenant_id, sha256, units)
);
CREATE INDEX meshes_tenant_created ON meshes (tenant_id, created_at, id);
CREATE INDEX meshes_sha256 ON meshes (sha256);

CREATE TABLE jobs (
    id                TEXT PRIMARY KEY NOT NULL,
    tenant_id         TEXT NOT NULL,
    kind              TEXT NOT NULL,
    state             TEXT NOT NULL
                      CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    progress          DOUBLE PRECISION NOT NULL DEFAULT 0,
    stage             TEXT,
    attempts          INTEGER NOT NULL DEFAULT 0,
    max_attempts      INTEGER NOT NULL DEFAULT 3,
    payload           TEXT NOT NULL,
    result            TEXT,
    error_code        TEXT,
    error_message     TEXT,
    cancel_requested  INTEGER NOT NULL DEFAULT 0,
    lease_owner       TEXT,
    lease_expires_at  BIGINT,
    -- Earliest time a queued job may be claimed (retry back-off).
    run_after         BIGINT NOT NULL,
    created_at        BIGINT NOT NULL,
    started_at        BIGINT,
    finished_at       BIGINT,
    updated_at        BIGINT NOT NULL
);
CREATE INDEX jobs_claim ON jobs (state, run_after, created_at);
CREATE INDEX jobs_tenant_created ON jobs (tenant_id, created_at, id);
