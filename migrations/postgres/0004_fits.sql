-- PostgreSQL twin of ../0004_fits.sql (same tables, columns and indexes; kept in step by
-- store::db's migration-pairing test).

-- Model fits of patient scans (SPEC 1.4): one row per successful fit job. The row is the commit
-- point: the fitted mesh blob (fits/<id>/fit.ply) is written first, so a crash mid-write leaves
-- no visible half-written fit, only an unreferenced blob that a re-run overwrites.

CREATE TABLE fits (
    id          TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL,
    model_id    TEXT NOT NULL,
    -- The scan: a stored mesh (uploaded directly, or by a raw-body fit request).
    mesh_id     TEXT NOT NULL,
    job_id      TEXT NOT NULL,
    -- The fit report, options and landmark grid as JSON.
    summary     TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);
CREATE INDEX fits_tenant_created ON fits (tenant_id, created_at, id);
CREATE INDEX fits_model ON fits (tenant_id, model_id);
