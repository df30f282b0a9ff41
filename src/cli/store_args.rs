//! Where the data lives: the flags every command that opens the store shares (`serve`,
//! `worker`, `keys`, `audit`), flattened into each command's arguments.

use std::path::PathBuf;

use clap::Args;

#[derive(Debug, Clone, Args)]
pub struct StoreArgs {
    /// Directory of the SQLite database (`aorta-ssm.db`) and the blobs; created on start.
    #[arg(long, env = "AORTA_SSM_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Database URL; default `sqlite://<data-dir>/aorta-ssm.db`.
    #[arg(long, env = "AORTA_SSM_DATABASE_URL")]
    pub database_url: Option<String>,
}

impl StoreArgs {
    /// A default config rooted at these locations.
    pub fn config(&self) -> crate::service::Config {
        let mut c = crate::service::Config::new(&self.data_dir);
        c.database_url = self.database_url.clone();
        c
    }
}
