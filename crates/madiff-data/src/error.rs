//! The crate's error type: every variant names the file, and where it applies the field.

use std::path::{Path, PathBuf};

/// A failure to read, parse or interpret a dataset file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file or folder could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// A required file or folder does not exist.
    #[error("{}: missing ({what})", path.display())]
    Missing {
        /// The path that was looked for.
        path: PathBuf,
        /// What it should have held.
        what: String,
    },
    /// The file is not a well-formed pickle.
    #[error("{}: {source}", path.display())]
    Pickle {
        /// The file.
        path: PathBuf,
        /// Where and why the pickle machine stopped.
        source: crate::pickle::PickleError,
    },
    /// The file is not a well-formed `.npy` array.
    #[error("{}: npy: {msg}", path.display())]
    Npy {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// The file is not well-formed JSON.
    #[error("{}: json: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message (line and column).
        source: serde_json::Error,
    },
    /// A CSV row is malformed.
    #[error("{}: line {line}: {msg}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong (names the column).
        msg: String,
    },
    /// A record parsed, but one of its fields is absent or has the wrong type, shape or value.
    #[error("{}: field `{field}`: {msg}", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// The field, as a path into the record (`hand_trajs.RIGHT.traj`).
        field: String,
        /// What is wrong.
        msg: String,
    },
    /// An argument (split, option) does not apply to this dataset.
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The dataset root or file the argument was applied to.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
}

impl DataError {
    /// An I/O failure on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            return DataError::Missing { path: path.to_path_buf(), what: source.to_string() };
        }
        DataError::Io { path: path.to_path_buf(), source }
    }

    /// A bad field in a record read from `path`.
    pub fn field(path: &Path, field: impl Into<String>, msg: impl Into<String>) -> Self {
        DataError::Field { path: path.to_path_buf(), field: field.into(), msg: msg.into() }
    }

    /// A missing file or folder.
    pub fn missing(path: &Path, what: impl Into<String>) -> Self {
        DataError::Missing { path: path.to_path_buf(), what: what.into() }
    }

    /// An argument that does not apply.
    pub fn invalid(path: &Path, msg: impl Into<String>) -> Self {
        DataError::Invalid { path: path.to_path_buf(), msg: msg.into() }
    }
}

/// Read a whole file, mapping failures to [`DataError`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

impl From<madiff_files::WriteError> for DataError {
    fn from(e: madiff_files::WriteError) -> Self {
        DataError::Io { path: e.path, source: e.source }
    }
}
