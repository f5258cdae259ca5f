//! Case files read on a client's behalf: only from the directory the operator names with
//! `--data-dir`, only regular files, at most [`MAX_DATA_FILE_BYTES`].
//!
//! A job spec normally carries its case texts inline and the coordinator opens nothing for
//! it. With a data directory, a spec may instead name a file relative to it; the name is
//! canonicalized and must stay under the canonical directory (no escape by `..` or a
//! symlink), the file is opened without following a final symlink and without blocking (a
//! FIFO cannot hold a thread), and the open handle must be a regular file. Every refusal
//! names the path as the client wrote it and never the file's content; a missing file and
//! one outside the directory get the same answer, so a client cannot probe what exists
//! elsewhere on the server.

use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// Largest data file read, bytes (the largest case text a spec may carry).
pub const MAX_DATA_FILE_BYTES: usize = sim_core::env::MAX_CASE_TEXT_BYTES;

/// The operator's data directory, canonical.
#[derive(Debug, Clone)]
pub struct DataDir {
    root: PathBuf,
}

/// Why a data file cannot be read (the path as the client gave it).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DataError {
    /// Absolute, empty, or otherwise not a plain relative name.
    #[error("'{0}': name a file relative to the coordinator's data directory")]
    NotRelative(String),
    /// Missing, outside the directory, or not a regular file.
    #[error("'{0}': no regular file of that name in the coordinator's data directory")]
    NotFound(String),
    /// Over [`MAX_DATA_FILE_BYTES`].
    #[error("'{0}': larger than {MAX_DATA_FILE_BYTES} bytes")]
    TooLarge(String),
    /// Not UTF-8 (case files are text).
    #[error("'{0}': not UTF-8 text")]
    NotText(String),
    /// The read failed (the operating system's reason, which holds no content).
    #[error("'{0}': cannot read: {1}")]
    Io(String, String),
}

impl DataDir {
    /// The directory `path`, canonicalized.
    ///
    /// # Errors
    /// It does not exist or is not a directory.
    pub fn open(path: &Path) -> Result<DataDir, String> {
        let root = path
            .canonicalize()
            .map_err(|e| format!("--data-dir {}: {e}", path.display()))?;
        if !root.is_dir() {
            return Err(format!("--data-dir {}: not a directory", path.display()));
        }
        Ok(DataDir { root })
    }

    /// The canonical directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Reads the text of `name`, a path relative to the directory.
    ///
    /// # Errors
    /// See [`DataError`].
    pub fn read(&self, name: &Path) -> Result<String, DataError> {
        let shown = name.display().to_string();
        // Relative names only: an absolute one would make `join` discard the root.
        if shown.is_empty()
            || !name.components().all(|c| {
                matches!(
                    c,
                    Component::Normal(_) | Component::CurDir | Component::ParentDir
                )
            })
        {
            return Err(DataError::NotRelative(shown));
        }
        let not_found = || DataError::NotFound(shown.clone());
        // Canonicalizing resolves every `..` and symlink without opening the file itself.
        let path = self
            .root
            .join(name)
            .canonicalize()
            .map_err(|_| not_found())?;
        if !path.starts_with(&self.root) {
            tracing::warn!(name = %shown, "a job named a file outside the data directory");
            return Err(not_found());
        }
        let mut file = open_no_block(&path).map_err(|_| not_found())?;
        // The handle's own metadata: what was opened, whatever the path points to now.
        let meta = file
            .metadata()
            .map_err(|e| DataError::Io(shown.clone(), e.kind().to_string()))?;
        if !meta.is_file() {
            return Err(not_found());
        }
        if meta.len() > MAX_DATA_FILE_BYTES as u64 {
            return Err(DataError::TooLarge(shown));
        }
        // Bounded even if the file grows while it is read.
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        (&mut file)
            .take(MAX_DATA_FILE_BYTES as u64 + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| DataError::Io(shown.clone(), e.kind().to_string()))?;
        if bytes.len() > MAX_DATA_FILE_BYTES {
            return Err(DataError::TooLarge(shown));
        }
        String::from_utf8(bytes).map_err(|_| DataError::NotText(shown))
    }
}

/// Opens for reading without following a final symlink (the canonical path has none, so one
/// there now was put in after the check) and without blocking on a FIFO or a device.
#[cfg(unix)]
fn open_no_block(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(path)
}

#[cfg(not(unix))]
fn open_no_block(path: &Path) -> std::io::Result<std::fs::File> {
    if !std::fs::metadata(path)?.is_file() {
        return Err(std::io::ErrorKind::InvalidInput.into());
    }
    std::fs::File::open(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_under_the_directory_are_read() {
        let base = std::env::temp_dir().join(format!("fidvr-datadir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let root = base.join("data");
        std::fs::create_dir_all(root.join("cases")).unwrap();
        std::fs::write(root.join("cases/a.raw"), "case text\n").unwrap();
        std::fs::write(base.join("secret"), "SECRET-7781\n").unwrap();
        let d = DataDir::open(&root.join("cases/..")).unwrap();
        assert_eq!(d.read(Path::new("cases/a.raw")).unwrap(), "case text\n");
        assert_eq!(
            d.read(Path::new("./cases/../cases/a.raw")).unwrap(),
            "case text\n"
        );
        let nf = |s: &str| DataError::NotFound(s.into());
        assert_eq!(d.read(Path::new("../secret")), Err(nf("../secret")));
        assert_eq!(
            d.read(Path::new("cases/none.raw")),
            Err(nf("cases/none.raw"))
        );
        // The directory itself is not a file.
        assert_eq!(d.read(Path::new("cases")), Err(nf("cases")));
        let abs = base.join("secret");
        assert!(matches!(d.read(&abs), Err(DataError::NotRelative(_))));
        assert!(matches!(
            d.read(Path::new("")),
            Err(DataError::NotRelative(_))
        ));
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(base.join("secret"), root.join("link.raw")).unwrap();
            assert_eq!(d.read(Path::new("link.raw")), Err(nf("link.raw")));
            // A symlink inside the directory to a file inside it is followed.
            std::os::unix::fs::symlink(root.join("cases/a.raw"), root.join("alias.raw")).unwrap();
            assert_eq!(d.read(Path::new("alias.raw")).unwrap(), "case text\n");
            let fifo = root.join("pipe.raw");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                // Refused at once, not a thread blocked until a writer comes.
                assert_eq!(d.read(Path::new("pipe.raw")), Err(nf("pipe.raw")));
            }
        }
        let big = std::fs::File::create(root.join("big.raw")).unwrap();
        big.set_len(MAX_DATA_FILE_BYTES as u64 + 1).unwrap();
        assert!(matches!(
            d.read(Path::new("big.raw")),
            Err(DataError::TooLarge(_))
        ));
        std::fs::write(root.join("bin.raw"), [0xff, 0xfe, 0x00]).unwrap();
        assert!(matches!(
            d.read(Path::new("bin.raw")),
            Err(DataError::NotText(_))
        ));
        for e in [
            d.read(Path::new("../secret")).unwrap_err(),
            d.read(&abs).unwrap_err(),
        ] {
            assert!(!e.to_string().contains("SECRET"), "{e}");
        }
        assert!(DataDir::open(&root.join("cases/a.raw")).is_err());
        std::fs::remove_dir_all(&base).unwrap();
    }
}
