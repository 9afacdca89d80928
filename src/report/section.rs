//! Sections: parts of the report that only some datasets get (the learned-vs-exact
//! comparison of risky_chain), each a plug-in run after the common pipeline with the
//! loaded dataset and the options, writing its own files and returning its Markdown.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::load::Dataset;
use super::options::ReportOptions;

/// What a section adds to the report.
#[derive(Debug, Clone)]
pub struct Section {
    /// Appended to report.md and to the printed table.
    pub md: String,
    /// The PNG of each figure it wrote (each has an SVG next to it).
    pub figures: Vec<PathBuf>,
}

/// A section: `None` when it does not apply to the dataset; it writes its files into
/// the output directory it is given.
pub type Plugin = fn(&Dataset, &ReportOptions, &Path) -> Result<Option<Section>>;
