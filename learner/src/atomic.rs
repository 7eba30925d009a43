//! Whole-file writes that a crash cannot tear: the bytes go to a temporary
//! file beside the target, are fsynced, renamed over the target, and the
//! folder is fsynced, so a reader sees the old file or the new one.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary file [`write`] uses for `path`: its name with `.tmp` appended.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Replaces `path` with `bytes` atomically (see the module docs).
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temp_path(path);
    {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::File::open(dir).and_then(|d| d.sync_all())?;
    }
    Ok(())
}
