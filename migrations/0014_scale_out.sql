-- Scale-out (issue 14): worker process incarnations, and the worker that last ran each job.
-- Portable SQL, identical on SQLite and PostgreSQL.

-- One row per process that runs workers. Lease owners are `<id>/<n>`. A process on the same
-- host (same host key: name, kernel boot, pid namespace) that finds `pid` gone, or reused by a
-- process started at another time than `proc_start`, marks the row stopped and expires the
-- dead process's leases at once.
CREATE TABLE workers (
    id            TEXT PRIMARY KEY NOT NULL,
    host          TEXT NOT NULL,
    pid           BIGINT NOT NULL,
    -- The kernel's start time of the pid (clock ticks since boot), NULL when unknown.
    proc_start    BIGINT,
    started_at    BIGINT NOT NULL,
    heartbeat_at  BIGINT NOT NULL,
    stopped_at    BIGINT
);
CREATE INDEX workers_host_live ON workers (host, stopped_at);

-- The lease owner of the job's latest run, kept after it ends (the lease owner is cleared).
ALTER TABLE jobs ADD COLUMN worker_id TEXT;
CREATE INDEX jobs_lease_owner ON jobs (lease_owner);
