//! What a component is told when it is built: only what it needs, never the whole pipeline.

use std::path::{Path, PathBuf};

use crate::bus::Topic;

/// The step of the window stage(s) feeding a component's first input, as the pipeline says.
#[derive(Debug, Clone, PartialEq)]
pub enum UpstreamDt {
    /// Every window stage producing it has this dt.
    Known(f64),
    /// No window stage produces the first input (or there is no input).
    None,
    /// Several window stages produce it, with these different steps.
    Disagree(Vec<f64>),
}

/// Context given to `build()`.
#[derive(Debug, Clone)]
pub struct BuildCx<'a> {
    /// Where relative paths of the config start (the pipeline file's folder).
    pub base_dir: &'a Path,
    pub site: &'a str,
    pub id: &'a str,
    pub type_name: &'a str,
    pub inputs: &'a [Topic],
    pub output: Option<&'a Topic>,
    pub upstream_dt: UpstreamDt,
}

impl BuildCx<'_> {
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
    pub fn site(&self) -> &str {
        self.site
    }
    pub fn id(&self) -> &str {
        self.id
    }
}
