//! Surface rows: one per preprocessed mesh, the summary kept as JSON; every query takes the
//! tenant and filters by it. The surface and stage meshes live in the blob store.

use super::{Cursor, Db, Page, StoreError};

/// A stored surface.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceRecord {
    pub id: String,
    pub tenant_id: String,
    pub mesh_id: String,
    pub job_id: String,
    pub summary: serde_json::Value,
    pub created_at: i64,
    /// What it was made from and for (a training's role and options, hashed), so a later
    /// training can reuse it; `None` for a surface made on its own.
    pub reuse_key: Option<String>,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: String,
    tenant_id: String,
    mesh_id: String,
    job_id: String,
    summary: String,
    created_at: i64,
    reuse_key: Option<String>,
}

impl TryFrom<Row> for SurfaceRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let summary = serde_json::from_str(&r.summary)
            .map_err(|e| StoreError::Corrupt(format!("surface {} summary: {e}", r.id)))?;
        Ok(SurfaceRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            mesh_id: r.mesh_id,
            job_id: r.job_id,
            summary,
            created_at: r.created_at,
            reuse_key: r.reuse_key,
        })
    }
}

const COLUMNS: &str = "id, tenant_id, mesh_id, job_id, summary, created_at, reuse_key";

/// Inserts the row, or replaces it when the same job ran again (its id is fixed in the payload).
pub async fn upsert(db: &Db, r: &SurfaceRecord) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO surfaces (id, tenant_id, mesh_id, job_id, summary, created_at, reuse_key) \
         VALUES ($1, $2, $3, $4, $5, $6, $7) \
         ON CONFLICT (id) DO UPDATE SET summary = excluded.summary, job_id = excluded.job_id",
    )
    .bind(&r.id)
    .bind(&r.tenant_id)
    .bind(&r.mesh_id)
    .bind(&r.job_id)
    .bind(r.summary.to_string())
    .bind(r.created_at)
    .bind(r.reuse_key.as_deref())
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// The newest surface of the tenant's mesh `mesh_id` made under `reuse_key`, if any.
pub async fn find_reusable(
    db: &Db,
    tenant: &str,
    mesh_id: &str,
    reuse_key: &str,
) -> Result<Option<SurfaceRecord>, StoreError> {
    let row: Option<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM surfaces WHERE tenant_id = $1 AND mesh_id = $2 \
         AND reuse_key = $3 ORDER BY created_at DESC, id DESC LIMIT 1"
    )))
    .bind(tenant)
    .bind(mesh_id)
    .bind(reuse_key)
    .fetch_optional(&db.pool)
    .await?;
    row.map(SurfaceRecord::try_from).transpose()
}

pub async fn get(db: &Db, tenant: &str, id: &str) -> Result<Option<SurfaceRecord>, StoreError> {
    let row: Option<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM surfaces WHERE tenant_id = $1 AND id = $2"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    row.map(SurfaceRecord::try_from).transpose()
}

/// Newest first, `limit` per page, continuing after `cursor`; optionally one mesh's surfaces.
pub async fn list(
    db: &Db,
    tenant: &str,
    mesh_id: Option<&str>,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<SurfaceRecord>, StoreError> {
    super::list_children::<Row, SurfaceRecord>(
        db,
        ["surfaces", COLUMNS, "mesh_id"],
        tenant,
        mesh_id,
        limit,
        cursor,
        |x| (x.created_at, &x.id),
    )
    .await
}

/// What a surface row's `summary` holds: the API's surface fields (SPEC 2) and the full report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceSummary {
    pub stages: Vec<crate::preprocess::StageRecord>,
    pub fit_rms_mm: f64,
    pub fit_max_mm: f64,
    pub stretch: f64,
    pub flipped_triangles: usize,
    pub generatrix: GeneratrixSummary,
    pub control_points: [usize; 2],
    pub degree: [usize; 2],
    pub grid: [usize; 2],
    /// The stage meshes stored with the surface (names usable as `?stage=`).
    pub stage_meshes: Vec<String>,
    /// Every option, defaults filled in.
    pub options: serde_json::Value,
    /// Every stage's own report.
    pub report: serde_json::Value,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeneratrixSummary {
    pub seed_vertex: usize,
    /// The seed point A in the aligned frame (mm).
    pub seed_point: [f64; 3],
    pub vertices: usize,
    pub length_mm: f64,
}

/// Blob key of a surface's control net (JSON).
pub fn surface_key(id: &str) -> String {
    format!("surfaces/{id}/surface.json")
}

/// Blob key of the reference a training's reference surface gives the other meshes (the
/// aligned mesh, end anchors and seed point; `preprocess::Reference::to_json`).
pub fn reference_key(id: &str) -> String {
    format!("surfaces/{id}/reference.json")
}

/// Blob key of a surface's stage mesh (binary PLY, lossless doubles).
pub fn stage_key(id: &str, stage: &str) -> String {
    format!("surfaces/{id}/stages/{stage}.ply")
}
