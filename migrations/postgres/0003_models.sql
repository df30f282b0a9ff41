-- PostgreSQL twin of ../0003_models.sql (same tables, columns and indexes; kept in step by
-- store::db's migration-pairing test).

-- Shape models (SPEC 1.3): one row per POST /v1/models, status `training` until its train job
-- ends. The row is the commit point: the model blob (models/<id>/model.json) is written before
-- the row turns `ready`, so a crash mid-write never shows a half-written model.

CREATE TABLE models (
    id          TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL,
    name        TEXT NOT NULL,
    -- `training`, `ready` or `failed`.
    status      TEXT NOT NULL,
    job_id      TEXT NOT NULL,
    -- The request (mesh ids, options with defaults filled in) as JSON.
    request     TEXT NOT NULL,
    -- The training summary as JSON once ready; NULL before.
    summary     TEXT,
    -- Why training failed; NULL otherwise.
    error       TEXT,
    created_at  BIGINT NOT NULL,
    updated_at  BIGINT NOT NULL
);
CREATE INDEX models_tenant_created ON models (tenant_id, created_at, id);
