-- PostgreSQL twin of ../0002_surfaces.sql (same tables, columns and indexes; kept in step by
-- store::db's migration-pairing test).

-- Preprocessed surfaces (SPEC 1.2): one row per successful preprocess job. The row is the
-- commit point: its blobs (surfaces/<id>/...) are written first, so a crash mid-write leaves
-- no visible half-written surface, only unreferenced blobs that a re-run overwrites.

CREATE TABLE surfaces (
    id          TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL,
    mesh_id     TEXT NOT NULL,
    job_id      TEXT NOT NULL,
    -- The surface summary and full stage reports as JSON.
    summary     TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);
CREATE INDEX surfaces_tenant_created ON surfaces (tenant_id, created_at, id);
CREATE INDEX surfaces_mesh ON surfaces (tenant_id, mesh_id);
