//! `touchdown router`: the site's zenoh router in this process (see `bus::zenoh::open_router`).

use std::path::Path;

use anyhow::{Context, Result};
use tracing::info;
use zenoh::Wait;

pub fn execute(config: &Path, listen: &[String]) -> Result<()> {
    let session = touchdown::bus::zenoh::open_router(config, listen)
        .with_context(|| format!("starting the router from {}", config.display()))?;
    // zenoh has bound every listen endpoint once open returns (it fails otherwise).
    info!(zid = %session.zid(), config = %config.display(), ?listen, "router listening");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r,
            _ = term.recv() => Ok(()),
        }
    })?;
    info!("stopping the router");
    if let Err(e) = session.close().wait() {
        tracing::debug!(error = %e, "closing the router session");
    }
    Ok(())
}
