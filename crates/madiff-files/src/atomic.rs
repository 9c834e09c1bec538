//! Atomic file writes: the content goes to a temporary file in the target's folder, which is
//! then renamed over the target, so a reader sees either the old file or the complete new one,
//! never half a file. Every crate of the workspace writes its outputs through [`AtomicFile`]
//! (or [`write_atomic`] for bytes already in memory).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A temporary file beside `target`, renamed over it by [`AtomicFile::commit`] and removed when
/// dropped uncommitted (after an error, nothing is left behind).
///
/// The temporary name is `.<name>.tmp<pid>-<n>` in the target's folder (the rename is atomic
/// only within one file system), unique within the process and across processes.
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    temp: PathBuf,
    committed: bool,
}

impl AtomicFile {
    /// Reserves a temporary path beside `target` (nothing is created yet). Fails with
    /// `InvalidInput` when `target` has no file name.
    pub fn new(target: &Path) -> std::io::Result<Self> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let name = target.file_name().ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path (no file name)")
        })?;
        let dir = match target.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp = dir.join(format!(".{}.tmp{}-{n}", name.to_string_lossy(), std::process::id()));
        Ok(Self { target: target.to_path_buf(), temp, committed: false })
    }

    /// The temporary path to write the content to (by any means: `std::fs::write`, an encoder
    /// that takes a path, …).
    pub fn path(&self) -> &Path {
        &self.temp
    }

    /// The file the content will replace.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Creates (truncating) the temporary file for writing.
    pub fn create(&self) -> std::io::Result<std::fs::File> {
        std::fs::File::create(&self.temp)
    }

    /// Flushes the temporary file to disk when `durable` (an `fsync`; skip it for many small
    /// files whose set is marked complete by a durable file written last), then renames it over
    /// the target.
    pub fn commit(mut self, durable: bool) -> std::io::Result<()> {
        if durable {
            std::fs::OpenOptions::new().write(true).open(&self.temp)?.sync_all()?;
        }
        std::fs::rename(&self.temp, &self.target)?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

/// A failed atomic write: the target and what the operating system said (nothing was replaced).
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// The file that was to be written.
    pub path: PathBuf,
    /// What went wrong.
    #[source]
    pub source: std::io::Error,
}

/// Writes `bytes` to `path` atomically and durably (temporary file beside it, `fsync`, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_atomic_io(path, bytes, true).map_err(|source| WriteError { path: path.to_path_buf(), source })
}

/// [`write_atomic`] with a plain `std::io::Error` and the `fsync` optional.
pub fn write_atomic_io(path: &Path, bytes: &[u8], durable: bool) -> std::io::Result<()> {
    let file = AtomicFile::new(path)?;
    let mut f = file.create()?;
    f.write_all(bytes)?;
    if durable {
        f.sync_all()?;
    }
    drop(f);
    file.commit(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("madiff-atomic-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn replaces_the_target_and_leaves_no_temporary() {
        let d = scratch("replace");
        let p = d.join("a.bin");
        write_atomic(&p, b"old").unwrap();
        write_atomic_io(&p, b"new content", false).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new content");
        let names: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.bin")]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_uncommitted_file_is_removed_and_the_target_kept() {
        let d = scratch("drop");
        let p = d.join("keep.txt");
        std::fs::write(&p, "before").unwrap();
        {
            let f = AtomicFile::new(&p).unwrap();
            std::fs::write(f.path(), "half").unwrap();
            assert!(f.path().starts_with(&d) && f.target() == p);
        }
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "before");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn errors_name_the_target() {
        let d = scratch("missing");
        let p = d.join("no/such/folder/x.json");
        let e = write_atomic(&p, b"{}").unwrap_err();
        assert!(e.to_string().contains("x.json"), "{e}");
        assert!(AtomicFile::new(Path::new("/")).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
