//! SVG plots of the paper's Fig. 5 (placeholder until the plotting module lands).

use std::path::{Path, PathBuf};

use crate::analysis::{Analysis, Fig5Curves};

/// Writes the six panels of Fig. 5 into `dir`, returning the files written.
pub fn write_fig5(
    dir: &Path,
    _curves: &Fig5Curves,
    _a: &Analysis,
) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    Ok(Vec::new())
}
