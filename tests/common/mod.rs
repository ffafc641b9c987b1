//! What several integration tests share.

use std::path::{Path, PathBuf};

/// A scratch directory of this test process, empty at the start and removed when the
/// test ends.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `srecal-{suite}-{pid}-{name}` in the temp directory.
    pub fn new(suite: &str, name: &str) -> TempDir {
        let d = std::env::temp_dir().join(format!("srecal-{suite}-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        TempDir(d)
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
