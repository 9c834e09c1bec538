//! Configuration errors: a section names its key ([`FieldError`]); the file is added when the
//! whole experiment is checked ([`ConfigError`]).

use std::path::PathBuf;

/// A section's complaint about one of its keys (dotted, relative to the section until
/// [`FieldError::within`] prefixes the section's own key).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {msg}")]
pub struct FieldError {
    /// The offending key, dotted (`lr`, `goal.width`, then `optim.lr` …).
    pub field: String,
    /// What is wrong.
    pub msg: String,
}

impl FieldError {
    /// A complaint about `field`.
    pub fn new(field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self { field: field.into(), msg: msg.into() }
    }

    /// The same complaint with the key placed under `section` (`lr` → `optim.lr`).
    pub fn within(self, section: &str) -> Self {
        Self { field: format!("{section}.{}", self.field), msg: self.msg }
    }

    /// The complaint as an error of the file `path`.
    pub fn in_file(self, path: impl Into<PathBuf>) -> ConfigError {
        ConfigError::new(path, self.field, self.msg)
    }
}

/// A configuration file or value is invalid: the file, the dotted key and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {field}: {msg}")]
pub struct ConfigError {
    /// The configuration file (or a stand-in such as `<defaults>`).
    pub path: PathBuf,
    /// The offending key, dotted (`optim.lr`).
    pub field: String,
    /// What is wrong.
    pub msg: String,
    /// The underlying error (a TOML syntax error), when there is one.
    #[source]
    pub source: Option<Box<dyn std::error::Error + Send + Sync>>,
}

impl ConfigError {
    /// An error without an underlying cause.
    pub fn new(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self { path: path.into(), field: field.into(), msg: msg.into(), source: None }
    }

    /// An error caused by `source`.
    pub fn caused_by(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        msg: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self { source: Some(Box::new(source)), ..Self::new(path, field, msg) }
    }
}

/// `Ok` when `ok`, else a [`FieldError`] on `field`.
pub(crate) fn check(ok: bool, field: &str, msg: impl Into<String>) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(FieldError::new(field, msg))
    }
}
