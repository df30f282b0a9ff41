-- PostgreSQL twin of ../0013_keys_audit_webhooks.sql: the same tables; the append-only rule of
-- the audit log as a trigger function instead of SQLite's RAISE(ABORT).

-- Security (SPEC 3): API keys bound to a tenant and scopes, per-tenant webhook secrets, the
-- append-only audit log and durable webhook deliveries. Numbered after issue 13 so parallel
-- migration sets do not collide; portable SQL except the SQLite triggers noted below.

-- A key is stored only as the SHA-256 of its secret (hex). Revoked keys keep their row (their
-- id stays meaningful in the audit log) and never authenticate again.
CREATE TABLE api_keys (
    id            TEXT PRIMARY KEY NOT NULL,
    tenant_id     TEXT NOT NULL,
    key_hash      TEXT NOT NULL UNIQUE,
    -- Comma-separated, expanded: `read`, `read,write` or `read,write,admin`.
    scopes        TEXT NOT NULL,
    created_at    BIGINT NOT NULL,
    last_used_at  BIGINT,
    revoked_at    BIGINT
);
CREATE INDEX api_keys_tenant_created ON api_keys (tenant_id, created_at, id);

-- Per-tenant settings. The webhook secret signs deliveries (HMAC-SHA256), so it must be kept
-- as is, unlike the keys.
CREATE TABLE tenants (
    id              TEXT PRIMARY KEY NOT NULL,
    webhook_secret  TEXT NOT NULL,
    created_at      BIGINT NOT NULL,
    updated_at      BIGINT NOT NULL
);

-- Who did what to which resource. Never a client-given name: the route is the template
-- (`/v1/meshes/{id}`), the resource id a UUID this service issued.
CREATE TABLE audit_log (
    id           TEXT PRIMARY KEY NOT NULL,
    created_at   BIGINT NOT NULL,
    key_id       TEXT,
    tenant_id    TEXT NOT NULL,
    method       TEXT NOT NULL,
    route        TEXT NOT NULL,
    resource_id  TEXT,
    status       INTEGER NOT NULL,
    request_id   TEXT NOT NULL
);
CREATE INDEX audit_log_tenant_created ON audit_log (tenant_id, created_at, id);
CREATE INDEX audit_log_resource ON audit_log (tenant_id, resource_id);
-- Append-only, enforced by the database: a trigger function refuses every UPDATE and DELETE.
CREATE FUNCTION audit_log_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    RAISE EXCEPTION 'the audit log is append-only';
END;
$$;
CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log
    FOR EACH ROW EXECUTE FUNCTION audit_log_append_only();
CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log
    FOR EACH ROW EXECUTE FUNCTION audit_log_append_only();

-- One delivery per job that asked for a callback: `pending` until the job ends and the
-- receiver answers 2xx (`delivered`), or the retry window passes (`failed`).
CREATE TABLE webhook_deliveries (
    id                TEXT PRIMARY KEY NOT NULL,
    tenant_id         TEXT NOT NULL,
    job_id            TEXT NOT NULL UNIQUE,
    url               TEXT NOT NULL,
    state             TEXT NOT NULL CHECK (state IN ('pending', 'delivered', 'failed')),
    attempts          INTEGER NOT NULL DEFAULT 0,
    last_status       INTEGER,
    last_error        TEXT,
    next_attempt_at   BIGINT NOT NULL,
    first_attempt_at  BIGINT,
    lease_expires_at  BIGINT,
    -- The signed body, fixed at the first attempt so every retry sends the same bytes.
    body              TEXT,
    created_at        BIGINT NOT NULL,
    updated_at        BIGINT NOT NULL
);
CREATE INDEX webhook_deliveries_due ON webhook_deliveries (state, next_attempt_at);
