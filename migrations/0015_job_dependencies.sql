-- Jobs that wait for other jobs (issue 14): a training fans out one preprocess job per mesh and
-- runs when they have all ended. Portable SQL, identical on SQLite and PostgreSQL.

-- `job_id` is claimable only once every job it `depends_on` has ended (succeeded, failed or
-- cancelled); the waiting job itself decides what a failed dependency means. The rows are
-- written before the waiting job, in the same transaction, so no worker sees it without them.
CREATE TABLE job_deps (
    job_id      TEXT NOT NULL,
    depends_on  TEXT NOT NULL,
    PRIMARY KEY (job_id, depends_on)
);
CREATE INDEX job_deps_depends_on ON job_deps (depends_on);

-- What a surface was made from and for, so a training reuses a mesh's current surface instead
-- of preprocessing it again: a hash of the software version, the options and the role (the
-- reference of a training, or aligned to a given reference surface). NULL for surfaces that
-- `POST /v1/meshes/{id}/preprocess` made.
ALTER TABLE surfaces ADD COLUMN reuse_key TEXT;
CREATE INDEX surfaces_reuse ON surfaces (tenant_id, mesh_id, reuse_key);
